"""Safe serialization (msgpack, limits, schema, never pickle) and exact replay snapshots."""

from __future__ import annotations

import ast
import os
import pickle  # only to MAKE hostile files; the package must never unpickle
import zlib
from pathlib import Path

import msgpack
import numpy as np
import pytest

import a2cper_dist
from a2cper_dist.config import ReplayConfig
from a2cper_dist.persist import serialization
from a2cper_dist.persist.serialization import (
    EXT_BIGINT,
    EXT_NDARRAY,
    FILE_FORMAT_VERSION,
    SerializationError,
    pack,
    read_file,
    unpack,
    write_atomic,
)
from a2cper_dist.replay import PrioritizedReplay
from a2cper_dist.replay import snapshot as snap
from a2cper_dist.runtime.types import TransitionBatch

OBS_DIM = 3
CAPACITY = 16
MAX_BYTES = 1 << 20


def replay_cfg(capacity: int = CAPACITY, prioritized: bool = True, alpha: float = 0.6) -> ReplayConfig:
    return ReplayConfig(capacity=capacity, prioritized=prioritized, alpha=alpha, min_size=1, rate_tolerance=1000.0)


def random_batch(rng: np.random.Generator, n: int) -> TransitionBatch:
    return TransitionBatch(
        obs=rng.standard_normal((n, OBS_DIM)).astype(np.float32),
        action=rng.integers(0, 5, n).astype(np.int64),
        reward=rng.standard_normal(n).astype(np.float32),
        next_obs=rng.standard_normal((n, OBS_DIM)).astype(np.float32),
        discount=np.full(n, 0.97, np.float32),
        terminated=(rng.random(n) < 0.2).astype(np.float32),
        behaviour_probs=rng.random((n, 2)).astype(np.float32),
    )


def used_replay(fill: int, chunk: int = 5, prioritized: bool = True) -> PrioritizedReplay:
    """A replay that took ``fill`` inserts, sampled, had priorities updated (some stale)."""
    rng = np.random.default_rng(1)
    replay = PrioritizedReplay(replay_cfg(prioritized=prioritized), OBS_DIM, 2, batch_size=4, replay_ratio=0.5,
                               total_env_steps=1000, seed=7)
    added = 0
    while added < fill:
        n = min(chunk, fill - added)
        replay.add(random_batch(rng, n))
        added += n
        batch = replay.sample(2)
        replay.add(random_batch(rng, 3))  # may overwrite sampled slots: their updates go stale
        added += 3
        replay.update_priorities(batch.indices, batch.generations, rng.uniform(0.1, 3.0, batch.indices.shape))
    replay.limiter.insert_waits, replay.limiter.sample_waits = 3, 5
    return replay


def envelope(payload: bytes, *, magic: object = "a2cper", kind: object = "replay", schema: object = FILE_FORMAT_VERSION,
             crc: object = None) -> bytes:
    """An envelope around already-packed payload bytes, built with msgpack alone (for hostile files)."""
    head = msgpack.packb({"magic": magic, "kind": kind, "schema": schema,
                          "crc32": zlib.crc32(payload) if crc is None else crc})
    assert head[0] == 0x84  # a fixmap of 4: make it 5 and append the payload
    return bytes([0x85]) + head[1:] + msgpack.packb("payload") + payload


def array_ext(dtype: str, shape: list, raw: bytes) -> msgpack.ExtType:
    return msgpack.ExtType(EXT_NDARRAY, msgpack.packb([dtype, shape, raw], use_bin_type=True))


def assert_refused(path: Path, *words: str, **load_kwargs) -> str:
    """``snapshot.load`` refuses ``path`` with a message naming the file and each of ``words``."""
    kwargs = {"cfg": replay_cfg(), "max_bytes": MAX_BYTES} | load_kwargs
    with pytest.raises(SerializationError) as info:
        snap.load(path, **kwargs)
    message = str(info.value)
    assert str(path) in message, message
    problem = message.replace(str(path), "")  # tmp_path holds the test's name: look past it
    for word in words:
        assert word in problem.lower(), message
    return problem


@pytest.fixture
def saved(tmp_path: Path) -> Path:
    path = tmp_path / "replay.ckpt"
    snap.save(used_replay(43), path, MAX_BYTES)
    return path


# --- pack / unpack ---------------------------------------------------------------------------


def test_pack_round_trips_arrays_scalars_and_big_ints() -> None:
    payload = {
        "f4": np.arange(6, dtype=np.float32).reshape(2, 3), "f8": np.array([np.pi, -0.0, np.inf]),
        "i8": np.array([-(2**63), 2**63 - 1]), "i4": np.arange(3, dtype=np.int32), "b1": np.array([True, False]),
        "u1": np.frombuffer(b"\x00\xff", np.uint8), "scalar0d": np.array(2.5), "empty": np.zeros((0, 4), np.float32),
        "strided": np.arange(12.0).reshape(3, 4)[:, ::2], "big_endian": np.arange(3, dtype=">i8"),
        "ints": [0, -1, 2**64 - 1, -(2**63), 2**127 + 5, -(2**100)],
        "np_scalars": [np.float32(1.5), np.int64(-3), np.bool_(True)],
        "nested": {"s": "text", "b": b"\x00\x80", "none": None, "t": True, "f": 0.1, "tuple": (1, 2)},
    }
    out = unpack(pack("test", payload), "test", max_bytes=MAX_BYTES)
    assert set(out) == set(payload)
    for key in ("f4", "f8", "i8", "i4", "b1", "u1", "scalar0d", "empty", "strided", "big_endian"):
        assert out[key].shape == payload[key].shape, key
        assert out[key].dtype == payload[key].dtype.newbyteorder("="), key
        assert np.array_equal(out[key], payload[key]), key
        assert out[key].flags.writeable, key
    assert np.signbit(out["f8"][1])
    assert out["ints"] == payload["ints"] and all(type(v) is int for v in out["ints"])
    assert out["np_scalars"] == [1.5, -3, True]
    assert out["nested"] == {"s": "text", "b": b"\x00\x80", "none": None, "t": True, "f": 0.1, "tuple": [1, 2]}


def test_envelope_format_is_the_documented_one() -> None:
    """The wire format is pinned: a map {magic, kind, schema, crc32, payload} in that order."""
    body = msgpack.packb({"x": 1, "a": array_ext("<i4", [2], np.array([7, 8], "<i4").tobytes())}, use_bin_type=True)
    assert pack("replay", {"x": 1, "a": np.array([7, 8], np.int32)}) == envelope(body)
    wire = msgpack.unpackb(pack("k", {"v": 2**70}))["payload"]["v"]
    assert wire == msgpack.ExtType(EXT_BIGINT, (2**70).to_bytes(9, "big"))


@pytest.mark.parametrize("bad", [np.array([object()]), np.array(["s"]), np.zeros(2, np.float16),
                                 np.zeros(2, np.complex64), {1: "int key"}, {"s": {1, 2}}, 2**600])
def test_pack_refuses_what_cannot_round_trip(bad: object) -> None:
    with pytest.raises(SerializationError):
        pack("test", {"x": bad})


# --- replay snapshot round trip --------------------------------------------------------------


@pytest.mark.parametrize("fill,chunk,prioritized", [(5, 5, True), (43, 5, True), (40, 20, True), (43, 5, False)],
                         ids=["partial", "wrapped", "chunk-over-capacity", "uniform"])
def test_replay_round_trip_is_exact(tmp_path: Path, fill: int, chunk: int, prioritized: bool) -> None:
    original = used_replay(fill, chunk, prioritized)
    # Preconditions, so the comparisons below mean something.
    assert original.sampled > 0 and original.limiter.updates > 0
    if fill > CAPACITY:
        assert original.inserted > CAPACITY and original.size == CAPACITY
        assert original.generation.max() >= CAPACITY  # the ring wrapped
    else:
        assert original.size < CAPACITY
    if prioritized:
        assert original.max_priority > 1.0 and (original.stale_updates > 0) == (fill > CAPACITY)
        assert len(np.unique(original.tree.get(np.arange(original.size)))) > 2
    fresh = np.random.default_rng(7).bit_generator.state
    assert original.rng.bit_generator.state != fresh

    path = tmp_path / "replay.ckpt"
    nbytes = snap.save(original, path, MAX_BYTES)
    assert nbytes == path.stat().st_size
    restored = snap.load(path, original.cfg, MAX_BYTES, obs_dim=OBS_DIM)

    for name, a, b in zip(TransitionBatch._fields, original.storage, restored.storage):
        assert a.dtype == b.dtype and a.shape == b.shape, name
        assert np.array_equal(a, b), name
    assert restored.generation.dtype == np.int64 and np.array_equal(restored.generation, original.generation)
    assert np.array_equal(restored.tree.nodes, original.tree.nodes)  # leaves and rebuilt internal nodes, bit for bit
    assert np.array_equal(restored.tree.maxes, original.tree.maxes)
    assert restored.tree.total == original.tree.total
    assert restored.max_priority == original.max_priority
    for name in ("inserted", "sampled", "stale_updates", "batch_size", "total_env_steps", "size", "beta"):
        assert getattr(restored, name) == getattr(original, name), name
    for name in ("ratio", "min_size", "tolerance", "inserts", "updates", "insert_waits", "sample_waits"):
        assert getattr(restored.limiter, name) == getattr(original.limiter, name), name
    assert restored.rng.bit_generator.state == original.rng.bit_generator.state

    a, b = original.sample(2), restored.sample(2)
    assert np.array_equal(a.indices, b.indices)
    assert np.array_equal(a.generations, b.generations)
    assert a.weights.dtype == b.weights.dtype and np.array_equal(a.weights, b.weights)
    for x, y in zip(a.data, b.data):
        assert np.array_equal(x, y)


def test_a_snapshot_of_the_old_format_loads_and_takes_its_max_priority_from_the_leaves() -> None:
    """Before the max-tree, ``max_priority`` was the largest priority ever seen; it is dropped on restore."""
    replay = used_replay(43)
    state = snap.snapshot(replay)
    live = float(state["priorities"].max())
    state["max_priority"] = 500.0  # what an early outlier left in an old snapshot
    restored = snap.restore(state, replay_cfg())
    assert restored.max_priority == live < 500.0
    restored.add(random_batch(np.random.default_rng(2), 1))
    assert restored.tree.get(np.array([(restored.inserted - 1) % CAPACITY]))[0] == live
    del state["max_priority"]
    assert snap.restore(state, replay_cfg()).max_priority == live


def test_a_snapshot_without_the_limiter_offset_and_beta_schedule_restores_as_though_neither_moved() -> None:
    state = snap.snapshot(used_replay(43))
    for key in ("limiter_offset", "beta_anneal_start", "beta_anneal_done"):
        del state[key]
    restored = snap.restore(state, replay_cfg())
    assert restored.limiter.offset == 0.0 and (restored.beta_anneal_start, restored.beta_anneal_done) == (0, 0.0)


def test_snapshot_stores_only_the_filled_slots() -> None:
    state = snap.snapshot(used_replay(5))
    assert state["size"] == 8 < CAPACITY
    assert state["storage"]["obs"].shape == (8, OBS_DIM) and state["generation"].shape == (8,)
    assert state["priorities"].shape == (8,) and np.all(state["priorities"] > 0)


# --- refusals ------------------------------------------------------------------------------


def test_refuses_truncated_file(saved: Path) -> None:
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2])
    assert_refused(saved, "truncated")


def test_refuses_corrupted_file(saved: Path) -> None:
    data = bytearray(saved.read_bytes())
    # Inside the stored observations (a flipped length header would read as truncated instead).
    obs = snap.snapshot(used_replay(43))["storage"]["obs"].tobytes()
    mid = data.find(obs) + len(obs) // 2
    assert mid > len(obs) // 2
    data[mid : mid + 4] = bytes(b ^ 0xFF for b in data[mid : mid + 4])
    saved.write_bytes(bytes(data))
    assert_refused(saved, "corrupted")


def test_every_single_byte_flip_is_refused(saved: Path) -> None:
    """msgpack has no checksum of its own; the envelope's crc32 catches flips inside array data."""
    data = saved.read_bytes()
    for i in range(len(data)):
        bad = bytearray(data)
        bad[i] ^= 0xFF
        with pytest.raises(SerializationError, match="replay.ckpt"):
            unpack(bytes(bad), "replay", max_bytes=MAX_BYTES, source=str(saved))


def test_refuses_trailing_bytes(saved: Path) -> None:
    saved.write_bytes(saved.read_bytes() + b"\x00")
    assert_refused(saved, "trailing")


def test_refuses_other_schema_version(saved: Path) -> None:
    saved.write_bytes(envelope(msgpack.packb({}), schema=FILE_FORMAT_VERSION + 1))
    assert_refused(saved, "schema", str(FILE_FORMAT_VERSION + 1))


def test_refuses_wrong_kind(tmp_path: Path) -> None:
    path = tmp_path / "learner.ckpt"
    path.write_bytes(pack("learner", {"x": 1}))
    assert_refused(path, "kind", "learner")


@pytest.mark.parametrize("data", [envelope(msgpack.packb({}), magic="other"), msgpack.packb({"kind": "replay"}),
                                  msgpack.packb([1, 2, 3]), b"PK\x03\x04 not msgpack"],
                         ids=["magic", "none", "list", "zip"])
def test_refuses_wrong_magic(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "other.bin"
    path.write_bytes(data)
    problem = assert_refused(path)
    assert "magic" in problem or "corrupted" in problem, problem


@pytest.mark.parametrize("protocol", [0, 2, pickle.HIGHEST_PROTOCOL])
def test_refuses_pickle_and_never_unpickles(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, protocol: int) -> None:
    def boom(*_args, **_kwargs):
        raise AssertionError("pickle was called")

    path = tmp_path / "hostile.ckpt"
    path.write_bytes(pickle.dumps({"magic": "a2cper", "kind": "replay", "payload": {}}, protocol=protocol))
    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, boom)
    problem = assert_refused(path)
    if protocol >= 2:
        assert "pickle" in problem, problem


@pytest.mark.parametrize("ext,words", [
    (array_ext("|O", [2], b"\x00" * 16), ("dtype", "|o")),
    (array_ext("<f2", [2], b"\x00" * 4), ("dtype",)),
    (array_ext("<f4", [1000, 1000], b"\x00" * 16), ("shape", "4000000 bytes", "16 are present")),
    (array_ext("<f4", [2**40, 2**40], b"\x00" * 16), ("shape",)),  # never allocated
    (array_ext("<f4", [4], b"\x00" * 17), ("shape",)),
    (array_ext("<f4", [-1], b""), ("shape",)),
    (array_ext("|b1", [2], b"\x01\x07"), ("bool",)),
    (msgpack.ExtType(EXT_NDARRAY, b"\xc1garbage"), ("array",)),
    (msgpack.ExtType(7, b"\x00"), ("ext code 7",)),
    (msgpack.Timestamp(0), ("timestamp",)),
    (msgpack.ExtType(EXT_BIGINT, b"\x01" * 65), ("bigint",)),
], ids=["object", "float16", "shape-too-big", "shape-huge", "bytes-too-many", "negative-dim", "bool-bytes",
        "garbage", "unknown-code", "timestamp", "bigint-too-long"])
def test_refuses_bad_ext(tmp_path: Path, ext: object, words: tuple[str, ...]) -> None:
    path = tmp_path / "bad-ext.ckpt"
    path.write_bytes(envelope(msgpack.packb({"storage": {"obs": ext}}, use_bin_type=True)))
    assert_refused(path, *words)


def test_refuses_file_larger_than_max_bytes_before_reading(saved: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*_args, **_kwargs):
        raise AssertionError("parsed or read despite the size limit")

    monkeypatch.setattr(serialization, "open", boom, raising=False)
    monkeypatch.setattr(serialization.msgpack, "Unpacker", boom)
    monkeypatch.setattr(serialization.msgpack, "unpackb", boom)
    assert saved.stat().st_size > 100
    assert_refused(saved, "max_bytes=100", str(saved.stat().st_size), max_bytes=100)
    with pytest.raises(SerializationError, match=r"^blob: .*max_bytes=100"):
        unpack(saved.read_bytes(), "replay", max_bytes=100, source="blob")


def test_save_refuses_a_snapshot_it_could_not_load(tmp_path: Path) -> None:
    path = tmp_path / "replay.ckpt"
    with pytest.raises(SerializationError, match="max_bytes=100"):
        snap.save(used_replay(43), path, max_bytes=100)
    assert not path.exists()


@pytest.mark.parametrize("cfg,kwargs,words", [
    (replay_cfg(capacity=32), {}, ("capacity", "16", "32")),
    (replay_cfg(alpha=0.5), {}, ("alpha",)),
    (replay_cfg(), {"obs_dim": 4}, ("obs_dim",)),
], ids=["capacity", "alpha", "obs_dim"])
def test_refuses_restore_into_an_incompatible_replay(saved: Path, cfg: ReplayConfig, kwargs: dict,
                                                    words: tuple[str, ...]) -> None:
    assert_refused(saved, *words, cfg=cfg, **kwargs)


def test_other_config_fields_come_from_the_new_config(saved: Path) -> None:
    cfg = ReplayConfig(capacity=CAPACITY, beta0=0.9, min_size=2, rate_tolerance=3.0)
    restored = snap.load(saved, cfg, MAX_BYTES)
    assert restored.cfg is cfg and restored.limiter.min_size == 2 and restored.limiter.tolerance == 3.0


def _tamper(state: dict, path: str, value: object) -> dict:
    *parents, leaf = path.split(".")
    node = state
    for p in parents:
        node = node[p]
    node[leaf] = value
    return state


@pytest.mark.parametrize("path,value,word", [
    ("storage.obs", np.zeros((CAPACITY, OBS_DIM), np.float64), "storage.obs"),
    ("storage.action", np.zeros(CAPACITY - 1, np.int64), "storage.action"),
    ("generation", np.arange(CAPACITY, dtype=np.int64), "generations"),
    ("generation", np.arange(CAPACITY, dtype=np.int32), "generation"),
    ("priorities", np.full(CAPACITY, -1.0), "priorities"),
    ("priorities", np.full(CAPACITY, np.nan), "priorities"),
    ("size", CAPACITY - 1, "size"),
    ("inserted", -1, "inserted"),
    ("sampled", True, "sampled"),
    ("max_priority", float("inf"), "max_priority"),
    ("limiter_offset", float("nan"), "limiter_offset"),
    ("beta_anneal_done", 1.5, "beta schedule"),
    ("beta_anneal_start", 10**6, "beta schedule"),
    ("limiter.updates", "7", "updates"),
    ("rng.bit_generator", "MT19937", "rng"),
    ("rng.state", {"state": 1}, "rng"),
], ids=lambda v: v if isinstance(v, str) else None)
def test_restore_refuses_inconsistent_state(path: str, value: object, word: str) -> None:
    state = _tamper(snap.snapshot(used_replay(43)), path, value)
    with pytest.raises(SerializationError, match=word) as info:
        snap.restore(state, replay_cfg(), source="ckpt-7")
    assert "ckpt-7" in str(info.value)


def test_restore_refuses_missing_fields() -> None:
    state = snap.snapshot(used_replay(43))
    del state["limiter"]
    with pytest.raises(SerializationError, match="limiter"):
        snap.restore(state, replay_cfg())


# --- atomic files --------------------------------------------------------------------------


def test_write_atomic_replaces_the_file_and_leaves_no_temp(tmp_path: Path) -> None:
    path = tmp_path / "state.ckpt"
    write_atomic(path, b"old")
    write_atomic(path, b"new contents")
    assert path.read_bytes() == b"new contents"
    assert os.listdir(tmp_path) == ["state.ckpt"]
    write_atomic(path, pack("k", {"v": 1}))
    assert read_file(path, "k", max_bytes=100) == {"v": 1}
    assert os.listdir(tmp_path) == ["state.ckpt"]


def test_failed_write_leaves_the_old_file_intact(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "state.ckpt"
    write_atomic(path, b"old")
    with pytest.raises(OSError):
        write_atomic(tmp_path / "missing-dir" / "state.ckpt", b"new")
    assert not (tmp_path / "missing-dir").exists()

    def fail(*_args, **_kwargs):
        raise OSError("disk full")

    for name in ("fsync", "replace"):
        with monkeypatch.context() as m:
            m.setattr(serialization.os, name, fail)
            with pytest.raises(OSError, match="disk full"):
                write_atomic(path, b"new")
        assert path.read_bytes() == b"old", name
        assert os.listdir(tmp_path) == ["state.ckpt"], name


def test_read_file_refuses_a_directory(tmp_path: Path) -> None:
    with pytest.raises(SerializationError, match="regular file"):
        read_file(tmp_path, "k", max_bytes=100)


# --- no pickle anywhere in the package --------------------------------------------------------

FORBIDDEN_MODULES = {"pickle", "_pickle", "cPickle", "cloudpickle", "dill", "shelve", "marshal", "joblib"}


def unsafe_loads(source: str) -> list[str]:
    """Imports of pickle-like modules, ``torch.load`` without ``weights_only=True``, ``allow_pickle=True``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [f"import {a.name}" for a in node.names if a.name.split(".")[0] in FORBIDDEN_MODULES]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] in FORBIDDEN_MODULES:
            found.append(f"from {node.module} import")
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
            kw = {k.arg: k.value for k in node.keywords}
            if (isinstance(func, ast.Attribute) and func.attr == "load" and isinstance(func.value, ast.Name)
                    and func.value.id == "torch"):
                safe = kw.get("weights_only")
                if not (isinstance(safe, ast.Constant) and safe.value is True):
                    found.append(f"torch.load without weights_only=True (line {node.lineno})")
            allow = kw.get("allow_pickle")
            if allow is not None and not (isinstance(allow, ast.Constant) and allow.value is False):
                found.append(f"allow_pickle (line {node.lineno})")
            if name in ("import_module", "__import__") and any(
                    isinstance(a, ast.Constant) and str(a.value).split(".")[0] in FORBIDDEN_MODULES for a in node.args):
                found.append(f"dynamic import of a pickle module (line {node.lineno})")
    return found


def test_the_static_check_catches_unsafe_code() -> None:
    assert unsafe_loads("import pickle") and unsafe_loads("import os, cloudpickle")
    assert unsafe_loads("from pickle import loads")
    assert unsafe_loads("import torch\ntorch.load(f)") and unsafe_loads("torch.load(f, weights_only=False)")
    assert unsafe_loads("np.load(f, allow_pickle=True)") and unsafe_loads("importlib.import_module('pickle')")
    assert not unsafe_loads("torch.load(f, map_location='cpu', weights_only=True)\nnp.load(f)\nimport msgpack")


def test_no_module_in_the_package_unpickles() -> None:
    root = Path(a2cper_dist.__file__).parent
    files = sorted(root.rglob("*.py"))
    assert root / "persist" / "serialization.py" in files and root / "replay" / "snapshot.py" in files
    problems = {str(f.relative_to(root)): found for f in files if (found := unsafe_loads(f.read_text()))}
    assert problems == {}
