"""Debian's real Prometheus server scrapes a short training run's endpoint."""

import json
import os
import shutil
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest
import yaml

from tests.integration.cluster import free_port

pytestmark = pytest.mark.ray
REPO = Path(__file__).resolve().parents[2]
HOST = "127.0.0.1"


def _require(binary: str) -> str:
    path = shutil.which(binary)
    if path is None:
        message = f"{binary} not found (Debian: apt-get install prometheus)"
        if os.environ.get("A2CPER_REQUIRE_PROMETHEUS") == "1":
            pytest.fail(message + "; A2CPER_REQUIRE_PROMETHEUS=1 makes it required")
        pytest.skip(message)
    return path


def _prometheus_config(metrics_port: int) -> dict:
    """deploy/prometheus.yml with its a2cper job pointed at this run, scraped every second."""
    cfg = yaml.safe_load((REPO / "deploy" / "prometheus.yml").read_text())
    job = next(j for j in cfg["scrape_configs"] if j["job_name"] == "a2cper")
    job["static_configs"] = [{"targets": [f"{HOST}:{metrics_port}"]}]
    cfg["scrape_configs"] = [job]
    cfg["global"].update(scrape_interval="1s", scrape_timeout="1s")
    return cfg


def _query(prom_port: int, expr: str) -> list[dict]:
    url = f"http://{HOST}:{prom_port}/api/v1/query?" + urllib.parse.urlencode({"query": expr})
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.load(r)["data"]["result"]


def test_prometheus_scrapes_a_training_run(tmp_path):
    prometheus, promtool = _require("prometheus"), _require("promtool")
    metrics_port, prom_port = free_port(), free_port()
    (tmp_path / "prometheus.yml").write_text(yaml.safe_dump(_prometheus_config(metrics_port)))
    prom = subprocess.Popen([prometheus, f"--config.file={tmp_path / 'prometheus.yml'}",
                             f"--web.listen-address={HOST}:{prom_port}", f"--storage.tsdb.path={tmp_path / 'tsdb'}"],
                            stdout=open(tmp_path / "prometheus.log", "w"), stderr=subprocess.STDOUT)
    run = subprocess.Popen([sys.executable, "-m", "a2cper_dist.launch", "--workers", "2", "--total-env-steps", "6000",
                            "--no-early-stop", "--metrics-port", str(metrics_port), "--run-dir", str(tmp_path / "run"),
                            "--set", "eval.episodes=3", "--set", "replay.min_size=500"],
                           cwd=REPO, stdout=open(tmp_path / "run.log", "w"), stderr=subprocess.STDOUT)
    try:
        seen: list[float] = []
        scrape = None
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and run.poll() is None:
            time.sleep(1.0)
            try:
                result = _query(prom_port, "a2cper_env_steps_total")
            except OSError:
                continue  # Prometheus still starting
            if result:
                value = float(result[0]["value"][1])
                if not seen or value != seen[-1]:
                    seen.append(value)
            if len(seen) >= 2 and scrape is None:  # the driver has polled its actors by now
                try:
                    with urllib.request.urlopen(f"http://{HOST}:{metrics_port}/metrics", timeout=5) as r:
                        scrape = r.read()
                except OSError:
                    pass
            if len(seen) >= 2 and scrape is not None:
                break
        assert len(seen) >= 2 and seen[-1] > seen[0], f"a2cper_env_steps_total as scraped: {seen}"
        up = _query(prom_port, 'up{job="a2cper"}')
        assert up and up[0]["value"][1] == "1"
        check = subprocess.run([promtool, "check", "metrics"], input=scrape, capture_output=True, timeout=30)
        assert check.returncode == 0, check.stdout + check.stderr
        assert b"a2cper_learner_updates_total" in scrape and b"a2cper_replay_size" in scrape
    finally:
        for proc in (run, prom):
            proc.terminate()
        for proc in (run, prom):
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
