"""The real command line in a subprocess: a short run's files, and one-line errors for bad input."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]


def launch(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run([sys.executable, "-m", "a2cper_dist.launch", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_short_run_writes_the_run_directory(tmp_path):
    run_dir = tmp_path / "run"
    proc = launch("--workers", "2", "--total-env-steps", "2000", "--run-dir", str(run_dir), "--no-early-stop",
                  "--set", "eval.every_env_steps=1000", "--set", "eval.episodes=3", "--set", "replay.min_size=500")
    assert proc.returncode == 0, proc.stderr[-3000:]
    last = proc.stdout.strip().splitlines()[-1]
    assert last.startswith(f"run dir: {run_dir}")
    assert {p.name for p in run_dir.iterdir()} >= {"config.yaml", "progress.csv", "curve.png", "summary.json"}
    summary = json.loads((run_dir / "summary.json").read_text())
    for key in ["env_id", "algo", "seed", "workers", "solved", "solved_at_env_steps", "solved_at_seconds",
                "env_steps", "updates", "wall_seconds", "eval_return_mean", "eval_return_std", "eval_episodes",
                "reward_threshold", "env_steps_per_second", "updates_per_second"]:
        assert key in summary, key
    assert summary["env_id"] == "CartPole-v1" and summary["workers"] == 2 and summary["env_steps"] >= 2000
    assert summary["updates"] > 0 and summary["reward_threshold"] == 475.0
    header, *rows = (run_dir / "progress.csv").read_text().splitlines()
    assert header.split(",")[:4] == ["env_steps", "updates", "wall_seconds", "eval_return_mean"]
    assert len(rows) == 2
    import yaml

    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert saved["run"]["total_env_steps"] == 2000 and saved["eval"]["episodes"] == 3
    assert saved["versions"]["torch"].startswith("2.")
    assert "env_steps" in proc.stdout and "eval" in proc.stdout  # live progress lines


@pytest.mark.parametrize("args, message", [
    (["--resume", "/nonexistent/run"], "no config.yaml there"),
    (["--env", "NoSuchEnv-v9"], "unknown env id"),
    (["--env", "Pendulum-v1"], "needs a Discrete"),
    (["--env", "nosuchmodule:Foo-v0"], "cannot import module"),
    (["--set", "learner.gamma=1.5"], "learner.gamma"),
    (["--set", "learner.nosuch=1"], "unknown config key learner.nosuch"),
    (["--set", "learner.tau=0"], "learner.tau"),
    (["--set", "learner.actor_lr=-1"], "learner.actor_lr"),
    (["--set", "replay.alpha=-0.1"], "replay.alpha"),
    (["--set", "replay.beta0=2"], "replay.beta0"),
    (["--set", "learner.batch_size=500", "--set", "replay.capacity=100"], "learner.batch_size"),
    (["--workers", "0"], "worker.num_workers"),
    (["--config", "/nonexistent/file.yaml"], "config file not found"),
    (["--set", "gamma"], "expected section.field=value"),
    (["--address", "nope"], "expected HOST:PORT"),
    (["--env", "tests.hostile_envs:TextInDict-v0"], "observation key 'mission': Text("),
    (["--env", "tests.hostile_envs:TextInDict-v0"], "is not supported; drop it with env wrapper FilterObservation"),
    (["--metrics-port", "70000"], "--metrics-port"),
])
def test_bad_input_is_one_line_error(args, message):
    proc = launch(*args, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_unreachable_cluster_is_a_quick_one_line_error():
    from tests.integration.cluster import free_port

    proc = launch("--address", f"127.0.0.2:{free_port()}", timeout=60)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Ray cluster" in lines[0], proc.stderr


def test_help_lists_every_flag_and_config_field():
    proc = launch("--help", timeout=60)
    assert proc.returncode == 0
    for flag in ["--env", "--workers", "--envs-per-worker", "--config", "--seed", "--total-env-steps", "--address",
                 "--run-dir", "--set", "--no-early-stop"]:
        assert flag in proc.stdout
    assert "learner.gamma" in proc.stdout and "replay.capacity" in proc.stdout


def test_env_with_only_non_finite_data_stops_with_a_clear_error(tmp_path):
    proc = launch("--env", "tests.hostile_envs:AlwaysNaNCartPole-v0", "--metrics-port", "0", "--in-process",
                  "--total-env-steps", "5000", "--run-dir", str(tmp_path / "run"), timeout=180)
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "transitions were rejected" in proc.stderr and "Traceback" not in proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "failed"


def test_sigterm_stops_cleanly_with_a_summary(tmp_path):
    import signal
    import time

    run_dir = tmp_path / "run"
    log = tmp_path / "stdout.txt"
    proc = subprocess.Popen([sys.executable, "-m", "a2cper_dist.launch", "--workers", "2", "--metrics-port", "0",
                             "--total-env-steps", "200000", "--run-dir", str(run_dir)],
                            cwd=REPO, stdout=open(log, "w"), stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and proc.poll() is None and "a2cper_dist:" not in log.read_text():
            time.sleep(0.5)  # the driver prints this line once Ray and the actors are up
        assert "a2cper_dist:" in log.read_text(), "the run never started"
        time.sleep(2)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["status"] == "terminated"
    # The embedded Ray's session directory ends in the driver's pid; its processes name it in their arguments.
    session = f"session_[0-9_-]*_{proc.pid}"
    for _ in range(20):
        leftover = subprocess.run(["pgrep", "-f", session], capture_output=True, text=True).stdout.split()
        if not leftover:
            break
        time.sleep(0.5)
    assert not leftover, f"Ray processes left behind: {leftover}"
    # The final checkpoint lets the run go on where it stopped.
    assert f"--resume {run_dir}" in log.read_text()
    stopped_at = summary["env_steps"]
    proc = launch("--resume", str(run_dir), "--metrics-port", "0", "--set", f"run.total_env_steps={stopped_at + 1500}",
                  "--set", "run.early_stop=false")
    assert proc.returncode == 0, proc.stderr[-3000:]
    resumed = json.loads((run_dir / "summary.json").read_text())
    assert resumed["resumes"] == 1 and resumed["env_steps"] >= stopped_at + 1500
    assert resumed["updates"] > summary["updates"]
    rows = (run_dir / "progress.csv").read_text().splitlines()[1:]
    steps = [int(r.split(",")[0]) for r in rows]
    assert steps == sorted(steps) and steps[-1] >= stopped_at + 1500  # one curve, continued
