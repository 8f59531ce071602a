"""The checkpoint directory: manifest last, keep-last-K, and the choice of the newest complete one."""

import json

import pytest

from a2cper_dist.checkpoint import CheckpointError, latest_checkpoint, write_checkpoint


def write(root, tag, keep=3):
    return write_checkpoint(root, tag, b"L%d" % tag, b"R%d" % tag, {"env_steps": tag}, keep)


def test_keeps_the_last_k_and_picks_the_newest(tmp_path):
    for tag in (100, 200, 300, 400):
        write(tmp_path, tag, keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt-000000000300", "ckpt-000000000400"]
    ck = latest_checkpoint(tmp_path, max_bytes=10_000)
    assert (ck.learner, ck.replay, ck.driver) == (b"L400", b"R400", {"env_steps": 400})


def test_a_checkpoint_without_manifest_is_never_chosen(tmp_path):
    write(tmp_path, 100)
    newer = write(tmp_path, 200)
    (newer / "manifest.json").unlink()  # as if the process died before the manifest was down
    assert latest_checkpoint(tmp_path, max_bytes=10_000).driver == {"env_steps": 100}


def test_a_damaged_part_falls_back_to_the_one_before(tmp_path):
    write(tmp_path, 100)
    newer = write(tmp_path, 200)
    (newer / "replay.msgpack").write_bytes(b"R2")  # truncated
    ck = latest_checkpoint(tmp_path, max_bytes=10_000)
    assert ck.driver == {"env_steps": 100}


def test_nothing_usable_is_an_error_naming_each_problem(tmp_path):
    only = write(tmp_path, 100)
    (only / "learner.pt").write_bytes(b"tampered")
    with pytest.raises(CheckpointError, match=r"learner.pt: sha256 does not match"):
        latest_checkpoint(tmp_path, max_bytes=10_000)
    manifest = json.loads((only / "manifest.json").read_text())
    manifest["schema"] = 99
    (only / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(CheckpointError, match="schema version 99"):
        latest_checkpoint(tmp_path, max_bytes=10_000)
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        latest_checkpoint(tmp_path / "nothing-here", max_bytes=10_000)


def test_a_part_over_the_limit_is_refused_before_it_is_read(tmp_path):
    write_checkpoint(tmp_path, 1, b"x" * 5000, b"r", {}, 3)
    with pytest.raises(CheckpointError, match="more than checkpoint.max_bytes=1000"):
        latest_checkpoint(tmp_path, max_bytes=1000)
