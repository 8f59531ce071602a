"""The driver's greedy evaluations as a share of a run's CPU, with and without stopping unreachable ones.

    python -m bench.eval_share                    # CartPole-v1, --workers 2, seed 1: both settings, one after the other
    python -m bench.eval_share --seed 0 --out /tmp/eval-share.json

Each setting is the real command, ``python -m a2cper_dist.launch --workers 2 --seed S`` (metrics and
checkpoints off), once with ``eval.stop_early=false`` (every evaluation runs its 20 episodes to the
end: the reference) and once as shipped. The run's CPU is every process of its tree (driver, Ray's
GCS and raylet, the actors), sampled with psutil every ``--sample-s`` seconds (each process's last
sample counts); the evaluations' CPU is ``eval_cpu_seconds`` of its ``summary.json`` (the driver
thread's CPU inside them). Goal (issue 21, item 4): the share under 5%, "solved" unchanged in meaning.
JSON: ``bench/results/eval-share-<timestamp>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

BENCH_DIR = Path(__file__).resolve().parent
GOAL = 0.05
TIMEOUT_S = 1800


def process_tree(root: psutil.Process) -> list[psutil.Process]:
    """``root`` and every descendant; none once ``root`` is gone."""
    try:
        return [root, *root.children(recursive=True)]
    except psutil.Error:
        return []


def tree_cpu(root: psutil.Process, last: dict[int, float]) -> None:
    """Records the CPU seconds (user + system) of ``root`` and every descendant into ``last`` (by pid)."""
    for p in process_tree(root):
        try:
            t = p.cpu_times()
            last[p.pid] = t.user + t.system
        except psutil.Error:
            pass


def run(tmp: Path, name: str, seed: int, extra: list[str], sample_s: float, tries: int = 2) -> dict[str, Any]:
    """One run; again (up to ``tries`` in all) when it failed, as Ray's node start can time out on a loaded machine."""
    for attempt in range(tries):
        row = run_once(tmp / f"{name}-{attempt}", seed, extra, sample_s)
        if "error" not in row:
            return {**row, "attempt": attempt + 1}
    return row


def run_once(run_dir: Path, seed: int, extra: list[str], sample_s: float) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "a2cper_dist.launch", "--workers", "2", "--seed", str(seed), "--run-dir",
           str(run_dir), "--metrics-port", "0", "--set", "checkpoint.every_seconds=0", *extra]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    root, last = psutil.Process(proc.pid), {}
    while proc.poll() is None and time.perf_counter() - t0 < TIMEOUT_S:
        tree_cpu(root, last)
        time.sleep(sample_s)
    if proc.poll() is None:
        proc.kill()
    out = proc.communicate()[0]
    wall = time.perf_counter() - t0
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {"error": out.strip().splitlines()[-3:]}
    stopped = sum(1 for line in (run_dir / "progress.csv").read_text().splitlines()[1:] if line.endswith(",1"))
    total = sum(last.values())
    return {"command": " ".join(cmd[1:]), "process_seconds": round(wall, 1), "run_cpu_seconds": round(total, 2),
            "eval_cpu_seconds": s.get("eval_cpu_seconds"), "eval_env_steps": s.get("eval_env_steps"),
            "eval_share": round(s["eval_cpu_seconds"] / total, 4) if total and s.get("eval_cpu_seconds") else None,
            "evaluations_stopped": stopped, "solved": s.get("solved"),
            "solved_at_env_steps": s.get("solved_at_env_steps"), "solved_at_seconds": s.get("solved_at_seconds"),
            "env_steps": s.get("env_steps"), "eval_return_mean": s.get("eval_return_mean")}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.eval_share", description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--only", choices=("whole", "stop_early"), default=None, help="run one setting only")
    p.add_argument("--in-process", action="store_true",
                   help="run.in_process (no Ray: for a machine too loaded for Ray's node to start); the run's CPU "
                        "is then the one process's, with none of Ray's overhead, so the share is an upper bound")
    p.add_argument("--total-env-steps", type=int, default=None, help="the runs' budget (default: the config's)")
    p.add_argument("--sample-s", type=float, default=0.5, help="seconds between CPU samples (default 0.5)")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/eval-share-<timestamp>.json)")
    args = p.parse_args(argv)
    rows: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="a2cper-eval-share-") as tmp:
        for name, extra in (("whole", ["--set", "eval.stop_early=false"]), ("stop_early", [])):
            if args.in_process:
                extra = [*extra, "--in-process"]
            if args.total_env_steps:
                extra = [*extra, "--total-env-steps", str(args.total_env_steps)]
            if args.only in (None, name):
                rows[name] = run(Path(tmp), name, args.seed, extra, args.sample_s)
                print(f"  {name}: {rows[name]}", file=sys.stderr, flush=True)
    print(f"{'setting':<12} {'eval CPU s':>10} {'run CPU s':>10} {'share':>7} {'eval steps':>11} {'solved at':>10}")
    for name, r in rows.items():
        if "error" in r:
            print(f"{name:<12} error: {r['error']}")
            continue
        share = f"{100 * r['eval_share']:.1f}%" if r["eval_share"] is not None else "-"
        print(f"{name:<12} {r['eval_cpu_seconds']:>10.2f} {r['run_cpu_seconds']:>10.1f} {share:>7} "
              f"{r['eval_env_steps']:>11,} {r['solved_at_env_steps'] or '-':>10}")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"eval-share-{stamp}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"timestamp": stamp, "argv": sys.argv[1:], "cpu_count": os.cpu_count(), "goal": GOAL,
                               "load_average": os.getloadavg(), "rows": rows}, indent=2) + "\n")
    print(f"JSON: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
