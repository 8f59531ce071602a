"""deploy/trainer-entrypoint.sh: joins the cluster, forwards SIGTERM to the launcher, leaves the cluster.

Run with a stand-in ``ray`` on PATH that logs its calls, and a stand-in launcher.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "deploy" / "trainer-entrypoint.sh"

# The launcher stand-in: says it runs, then exits 143 on SIGTERM (as the launcher does), or 0 at once
# when given "quick"; it writes its arguments first.
LAUNCHER = """
import signal, sys, time
open(sys.argv[1], "a").write("launcher " + " ".join(sys.argv[2:]) + "\\n")
if "quick" in sys.argv:
    sys.exit(0)
def stop(*_):
    time.sleep(0.3)  # a final checkpoint
    open(sys.argv[1], "a").write("launcher stopped\\n")
    sys.exit(143)
signal.signal(signal.SIGTERM, stop)
open(sys.argv[1] + ".ready", "w").close()
for _ in range(600):
    time.sleep(0.05)
sys.exit(3)
"""


def setup(tmp_path: Path) -> tuple[dict, Path, Path]:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    log = tmp_path / "calls.log"
    ray = bin_dir / "ray"
    ray.write_text(f'#!/bin/sh\necho "ray $*" >> {log}\n')
    ray.chmod(0o755)
    launcher = tmp_path / "launcher.py"
    launcher.write_text(LAUNCHER)
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}", "A2CPER_EXTRA_ARGS": "--no-early-stop --x 1"}
    return env, log, launcher


def test_sigterm_reaches_the_launcher_and_the_node_leaves_after_it(tmp_path):
    env, log, launcher = setup(tmp_path)
    proc = subprocess.Popen(["sh", str(SCRIPT), sys.executable, str(launcher), str(log), "--env", "CartPole-v1"],
                            env=env)
    deadline = time.monotonic() + 20
    while not Path(f"{log}.ready").exists():
        assert time.monotonic() < deadline and proc.poll() is None, "the launcher did not start"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 143
    calls = log.read_text().splitlines()
    assert calls[0].startswith("ray start --address=ray-head:6379 --num-cpus=0")
    assert calls[1] == "launcher --env CartPole-v1 --no-early-stop --x 1"
    assert calls[2:] == ["launcher stopped", "ray stop --grace-period 10"]


def test_a_run_that_ends_by_itself_keeps_its_exit_status_and_leaves_the_cluster(tmp_path):
    env, log, launcher = setup(tmp_path)
    rc = subprocess.run(["sh", str(SCRIPT), sys.executable, str(launcher), str(log), "quick"], env=env,
                        timeout=30, check=False).returncode
    assert rc == 0
    assert log.read_text().splitlines()[-1] == "ray stop --grace-period 10"
    env["A2CPER_EXTRA_ARGS"] = ""
    rc = subprocess.run(["sh", str(SCRIPT), "sh", "-c", "exit 7"], env=env, timeout=30, check=False).returncode
    assert rc == 7


def test_the_trainer_service_runs_it_and_the_image_has_it():
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    entry = compose["services"]["trainer"]["entrypoint"]
    assert entry == ["sh", "/app/deploy/trainer-entrypoint.sh"]
    assert "COPY deploy/trainer-entrypoint.sh deploy/" in (ROOT / "deploy" / "Dockerfile").read_text()
    assert "!deploy/trainer-entrypoint.sh" in (ROOT / ".dockerignore").read_text().splitlines()
