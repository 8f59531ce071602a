"""The experiment command end to end: the smoke preset, its report, and a rerun that skips what is done."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.e2e


def experiment(*args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "a2cper_dist.experiment", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=900)


def test_smoke_preset_writes_the_report_and_resumes(tmp_path):
    out = tmp_path / "smoke"
    proc = experiment("--preset", "smoke", "--jobs", "2", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "12 runs, 0 already done" in proc.stdout
    rep = out / "report"
    for name in ("report.md", "table.md", "results.json", "CartPole-v1.png", "ablations-CartPole-v1.png"):
        assert (rep / name).stat().st_size > 0, name
    assert (rep / "CartPole-v1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    results = json.loads((rep / "results.json").read_text())
    main = {r["variant"]: r for r in results["main"]}
    assert set(main) == {"a2cper", "dqn", "reinforce", "ac", "acer"}
    for r in main.values():
        assert r["seeds"] == 2 and r["failed"] == 0 and r["budget"] >= 3000
    assert {r["variant"] for r in results["ablations"]} == {"a2cper", "a2cper-no-attention"}
    text = (rep / "report.md").read_text()
    assert "The paper's claims, measured" in text and "| CartPole-v1 | acer |" in text
    # Every run dir holds its config, curve rows and summary; a rerun skips them all.
    run = out / "runs" / "CartPole-v1" / "ac" / "seed-1"
    assert {"config.yaml", "progress.csv", "summary.json", "experiment.json"} <= {p.name for p in run.iterdir()}
    again = experiment("--preset", "smoke", "--out", str(out), cwd=tmp_path)
    assert again.returncode == 0 and "12 runs, 12 already done, 0 to run" in again.stdout


def test_bad_suite_is_one_line_error(tmp_path):
    proc = experiment("--envs", "CartPole-v1", "--algos", "a2cper,ppo", "--budget", "100", cwd=tmp_path)
    assert proc.returncode == 2 and "unknown algorithm 'ppo'" in proc.stderr and "Traceback" not in proc.stderr


def test_sb3_reference_run_dir(tmp_path):
    pytest.importorskip("stable_baselines3")
    run_dir = tmp_path / "ref"
    proc = subprocess.run([sys.executable, "-m", "a2cper_dist.reference", "--env", "CartPole-v1", "--seed", "0",
                           "--total-env-steps", "2000", "--eval-every", "1000", "--eval-episodes", "3",
                           "--run-dir", str(run_dir)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["algo"] == "sb3-dqn-zoo" and summary["env_steps"] == 2000
    rows = (run_dir / "progress.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("env_steps,updates")
