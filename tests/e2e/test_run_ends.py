"""A run always ends: an env worker whose loop dies on the env's exception is restarted, or retired and named.

Early stop is off, so only the budget can end these runs; before the global budget they waited forever.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
ENV = "tests.hostile_envs:CrashingCartPole-v0"


def launch(run_dir: Path, crash: str, *args: str) -> tuple[subprocess.CompletedProcess, float]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "A2CPER_TEST_CRASH": crash}
    t = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "a2cper_dist.launch", "--env", ENV, "--workers", "2",
                           "--no-early-stop", "--run-dir", str(run_dir), "--set", "replay.min_size=500",
                           "--set", "worker.unhealthy_after_s=3", *args],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    return proc, time.monotonic() - t


def test_a_loop_killed_by_the_env_is_restarted_and_the_run_ends(tmp_path):
    """The two workers share a process: the one whose env raised restarts alone, in its thread (one restart in
    all; a restart of the process would count one for each)."""
    proc, _ = launch(tmp_path / "run", f"once:{tmp_path}:300", "--total-env-steps", "4000", "--workers-per-process",
                     "2", "--set", "eval.every_env_steps=4000", "--set", "eval.episodes=2")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (tmp_path / "crashed").exists()
    (failed,) = [line for line in proc.stdout.splitlines() if "restarting it" in line]
    assert "worker " in failed and "loop failed: RuntimeError: sensor unplugged" in failed
    assert any("restarted (1 restart(s))" in line for line in proc.stdout.splitlines())
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] in {"solved", "budget spent"} and summary["worker_restarts"] == 1
    assert summary["workers_alive"] == 2 and summary["env_steps"] >= 4000
    assert any("sensor unplugged" in event for event in summary["worker_events"])


def test_a_loop_that_always_dies_retires_its_workers_and_fails_the_run_naming_the_error(tmp_path):
    proc, _ = launch(tmp_path / "run", "always:300", "--total-env-steps", "1000000",
                           "--set", "worker.max_restarts=1", "--set", "eval.every_env_steps=1000000")
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "fewer than worker.min_workers=1" in last and "RuntimeError: sensor unplugged" in last, proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["workers_alive"] == 0 and summary["worker_restarts"] == 2


def test_an_evaluation_on_an_env_without_a_time_limit_ends_at_the_cap_and_says_so(tmp_path):
    """Before the cap, the driver's greedy evaluation looped forever on an env that never ends its episodes."""
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "a2cper_dist.launch", "--env", "tests.hostile_envs:Endless-v0",
                           "--in-process", "--workers", "1", "--total-env-steps", "1200", "--run-dir", str(run_dir),
                           "--set", "replay.min_size=500", "--set", "eval.every_env_steps=600",
                           "--set", "eval.episodes=2", "--set", "eval.max_episode_steps=150",
                           "--set", "checkpoint.every_seconds=0"],
                          cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"}, capture_output=True, text=True,
                          timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    cut = [line for line in proc.stdout.splitlines() if "cut at 150 steps" in line]
    assert len(cut) == 2 and "2 of 2 evaluation episode(s)" in cut[0], proc.stdout
    header, *rows = (run_dir / "progress.csv").read_text().splitlines()
    lengths = [float(row.split(",")[header.split(",").index("eval_length_mean")]) for row in rows]
    assert lengths == [150.0, 150.0]
