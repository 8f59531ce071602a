"""bench.learner_share's pure parts: variants, the roles of a run's processes, the CPU per update after the skip."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import pytest

from bench import learner_share

REPO = Path(__file__).resolve().parents[2]


def test_a_variant_is_a_name_with_overrides_and_an_optional_checkout():
    assert learner_share.parse_variant("shipped") == ("shipped", [], None)
    assert learner_share.parse_variant("k8:learner.batches_per_call=8,replay.rate_tolerance=8") == (
        "k8", ["learner.batches_per_call=8", "replay.rate_tolerance=8"], None)
    name, sets, tree = learner_share.parse_variant(f"old@{REPO}:learner.publish_every=20")
    assert (name, sets, tree) == ("old", ["learner.publish_every=20"], str(REPO))
    for bad in (":x=1", f"old@{REPO / 'docs'}"):  # no name; a folder that holds no package
        with pytest.raises(argparse.ArgumentTypeError, match="expected NAME"):
            learner_share.parse_variant(bad)


class FakeProc:
    def __init__(self, cmd: list[str]) -> None:
        self.cmd = cmd

    def cmdline(self) -> list[str]:
        return self.cmd


@pytest.mark.parametrize("cmd, role", [
    (["ray::LearnerShell.wait_newer_weights_ref"], "learner"),
    (["ray::ReplayShell"], "replay"),
    (["ray::EnvWorkerShell"], "env workers"),
    (["/venv/bin/python", "-m", "a2cper_dist.launch", "--workers", "2"], "driver"),
    (["/venv/bin/python", "/ray/_private/workers/default_worker.py", "--raylet-name=/tmp/raylet"], "ray other"),
    (["/ray/core/src/ray/raylet/raylet", "--node_ip_address=127.0.0.2"], "raylet"),
    (["/ray/core/src/ray/gcs/gcs_server", "--port=6379"], "gcs"),
])
def test_each_process_of_a_run_is_named_by_its_role(cmd, role):
    # a Ray worker process not yet an actor names the raylet in its arguments: it is not the raylet
    assert learner_share.role(FakeProc(cmd)) == role  # type: ignore[arg-type]


def test_the_last_progress_row_is_read_and_a_missing_file_is_none(tmp_path):
    assert learner_share.last_row(tmp_path) is None
    with open(tmp_path / "progress.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["env_steps", "updates"])
        w.writeheader()
        w.writerows([{"env_steps": 2500, "updates": 2000}, {"env_steps": 5000, "updates": 4400}])
    assert learner_share.last_row(tmp_path) == {"env_steps": "5000", "updates": "4400"}
