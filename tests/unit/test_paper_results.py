"""results/paper: the runs behind the comparison are in the repository, and the report rebuilds from them."""

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from a2cper_dist.research import report

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "results" / "paper"
RUN_FILES = {"config.yaml", "progress.csv", "summary.json", "experiment.json", "stdout.log"}


def ignored(paths: list[str]) -> set[str]:
    proc = subprocess.run(["git", "check-ignore", "--no-index", "--stdin"], cwd=REPO, input="\n".join(paths),
                          capture_output=True, text=True)
    assert proc.returncode in (0, 1), proc.stderr
    return set(proc.stdout.split())


def test_gitignore_keeps_run_files_of_results_and_drops_the_heavy_ones():
    run = "results/paper/runs/CartPole-v1/a2cper/seed-0"
    assert ignored([f"{run}/{name}" for name in sorted(RUN_FILES)]) == set()
    heavy = [f"{run}/curve.png", f"{run}/checkpoints/best/acting.pt", f"{run}/tensorboard/events.out", "runs/x/y.csv"]
    assert ignored(heavy) == set(heavy)


def committed_runs() -> Path:
    runs = PAPER / "runs"
    if not runs.is_dir():
        pytest.skip("results/paper/runs is not in this checkout (the grid's raw runs were never committed); "
                    "rerun `python -m a2cper_dist.experiment --suite configs/experiments/paper.yaml --jobs 2`")
    return runs


def test_committed_runs_are_small_text_files():
    runs = committed_runs()
    files = [p for p in runs.rglob("*") if p.is_file()]
    assert files
    for p in files:
        assert p.name in RUN_FILES, p
        assert p.stat().st_size < 2 * 1024**2, p
        p.read_text()  # text
    assert ignored([str(p.relative_to(REPO)) for p in files]) == set()


def test_the_report_rebuilds_from_the_committed_runs(tmp_path):
    runs = committed_runs()
    shutil.copytree(runs, tmp_path / "runs")
    committed = json.loads((PAPER / "report" / "results.json").read_text())
    report.write_report(tmp_path, committed["suite"])
    rebuilt = json.loads((tmp_path / "report" / "results.json").read_text())
    assert rebuilt["main"] == committed["main"]
    assert rebuilt["ablations"] == committed["ablations"]
    assert (tmp_path / "report" / "table.md").read_text() == (PAPER / "report" / "table.md").read_text()


def test_the_docs_show_the_committed_report_table():
    """docs/results.md's table is results/paper/report/table.md, as the report wrote it (paste it after a rerun)."""
    table = (PAPER / "report" / "table.md").read_text().strip()
    assert table.count("\n") >= 2
    assert table in (REPO / "docs" / "results.md").read_text()
