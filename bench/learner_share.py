"""The learner inside the running system against the same learner alone, and where the run's CPU goes.

    python -m bench.learner_share                                   # CartPole, the shipped settings, 2 rounds
    python -m bench.learner_share --variant k8:learner.batches_per_call=8,replay.rate_tolerance=8 --rounds 3
    python -m bench.learner_share --variant old@../old-checkout --variant new   # two versions of the code
    python -m bench.learner_share --steps 20000 --out /tmp/share.json

Issue 21, item 2: the learner inside the system should make at least 85% of its standalone updates/s in the
same update mode. Each round measures, one after the other, for every variant:

- **standalone**, once before and once after the system run (their mean is the reference: this machine's
  speed drifts by 2x within minutes): a fresh interpreter builds ``Learner`` with the variant's config
  (compiled before the first update, ``learner.compile=blocking``) and times ``update`` on random batches of
  the config's shape (``bench.run.learner_rate``: median of 3 windows of 2 s): what the learner makes with a
  core to itself.
- **in system**: the real command, ``python -m a2cper_dist.launch --config configs/cartpole.yaml --workers 2``,
  with ``learner.compile=blocking`` (so every update it makes is compiled, like the standalone one),
  ``run.early_stop=false`` and ``--steps`` env steps: the median ``updates_per_second`` of its progress rows
  after ``--skip-steps``; and the CPU seconds of every process of the run (sampled with psutil), by role:
  learner, replay, env workers, driver, Ray's own (raylet, GCS, the rest).

The ratio is in-system / standalone of the same round, so a busy hour slows both. JSON:
``bench/results/learner-share-<timestamp>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

from bench.eval_share import process_tree
from bench.run import progress_rows

BENCH_DIR = Path(__file__).resolve().parent
ROOT = BENCH_DIR.parent
CONFIG = ROOT / "configs" / "cartpole.yaml"
GOAL = 0.85
TIMEOUT_S = 900

STANDALONE = """
import json, sys
from a2cper_dist import config as config_mod
from bench.run import Timing, learner_rate
cfg = config_mod.load(sys.argv[1], sys.argv[2:])
rate, device = learner_rate(cfg, Timing(2.0, 3, 20))
print(json.dumps({"updates_per_second": rate, "device": device}))
"""


def role(proc: psutil.Process) -> str:
    """Which part of the run a process is, from its title (Ray names its actor processes ``ray::Class``)."""
    try:
        cmd = " ".join(proc.cmdline())
    except psutil.Error:
        return "ray other"
    for title, name in (("ray::LearnerShell", "learner"), ("ray::ReplayShell", "replay"),
                        ("ray::EnvWorkerShell", "env workers"), ("a2cper_dist.launch", "driver"),
                        ("default_worker.py", "ray other"), ("raylet/raylet", "raylet"), ("gcs_server", "gcs")):
        if title in cmd:
            return name
    return "ray other"


def sample_tree(root: psutil.Process, last: dict[int, tuple[str, float]]) -> None:
    """Records each process of ``root``'s tree: its role and its CPU seconds so far (user + system)."""
    for p in process_tree(root):
        try:
            t = p.cpu_times()
            # A Ray worker process takes its actor's title (ray::Class) only once the actor is created.
            name = last[p.pid][0] if p.pid in last and last[p.pid][0] != "ray other" else role(p)
            last[p.pid] = (name, t.user + t.system)
        except psutil.Error:
            pass


def tree_env(tree: str | None) -> dict[str, str] | None:
    """The environment that runs the package from source tree ``tree`` (first on PYTHONPATH), or None: as installed."""
    if tree is None:
        return None
    return {**os.environ, "PYTHONPATH": os.pathsep.join([tree, *filter(None, [os.environ.get("PYTHONPATH")])])}


def standalone_rate(sets: list[str], tree: str | None = None) -> dict[str, Any]:
    out = subprocess.run([sys.executable, "-c", STANDALONE, str(CONFIG), "learner.compile=blocking", *sets],
                         capture_output=True, text=True, cwd=tree or ROOT, timeout=TIMEOUT_S, env=tree_env(tree))
    if out.returncode != 0:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def last_row(run_dir: Path) -> dict[str, str] | None:
    try:
        rows = progress_rows(run_dir)
    except OSError:
        return None
    return rows[-1] if rows else None


def system_run(run_dir: Path, sets: list[str], seed: int, steps: int, skip: int, tree: str | None = None
               ) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "a2cper_dist.launch", "--config", str(CONFIG), "--workers", "2", "--seed", str(seed),
           "--run-dir", str(run_dir), "--metrics-port", "0"]
    for text in ("checkpoint.every_seconds=0", "learner.compile=blocking", "run.early_stop=false",
                 f"run.total_env_steps={steps}", *sets):
        cmd += ["--set", text]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=tree or ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=tree_env(tree))
    root = psutil.Process(proc.pid)
    cpu: dict[int, tuple[str, float]] = {}
    at_skip: tuple[dict[int, tuple[str, float]], int] | None = None  # the CPU and updates at the first row past skip
    while proc.poll() is None and time.perf_counter() - t0 < TIMEOUT_S:
        sample_tree(root, cpu)
        if at_skip is None:
            row = last_row(run_dir)
            if row is not None and int(row["env_steps"]) > skip:
                at_skip = (dict(cpu), int(row["updates"]))
        time.sleep(0.5)
    if proc.poll() is None:
        proc.kill()
    log = proc.communicate()[0]
    if proc.returncode != 0:
        return {"error": f"exit {proc.returncode}", "log_tail": log.strip().splitlines()[-5:]}
    rows = progress_rows(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text())
    rates = [float(r["updates_per_second"]) for r in rows if int(r["env_steps"]) > skip]
    by_role: dict[str, float] = {}
    for name, seconds in cpu.values():
        by_role[name] = round(by_role.get(name, 0.0) + seconds, 2)
    per_update: dict[str, float] = {}
    if at_skip is not None and int(rows[-1]["updates"]) > at_skip[1]:
        n = int(rows[-1]["updates"]) - at_skip[1]
        for pid, (name, seconds) in cpu.items():
            per_update[name] = per_update.get(name, 0.0) + (seconds - at_skip[0].get(pid, (name, 0.0))[1]) * 1e3 / n
        per_update = {k: round(v, 3) for k, v in per_update.items()}
    train = float(summary.get("train_seconds") or 0.0)
    return {"updates_per_second": statistics.median(rates) if rates else None, "rows": len(rates),
            "run_updates_per_second": summary.get("updates_per_second"), "train_seconds": train,
            "learner_busy_fraction": summary.get("learner_busy_fraction"), "updates": summary.get("updates"),
            "cpu_seconds": by_role, "cpu_ms_per_update_after_skip": per_update,
            "cores_busy": round(sum(by_role.values()) / max(time.perf_counter() - t0, 1e-9), 2),
            "wall_seconds": round(time.perf_counter() - t0, 1), "learner_compile": summary.get("learner_compile")}


def parse_variant(text: str) -> tuple[str, list[str], str | None]:
    """``NAME[@TREE][:key=value,...]``: TREE, a source tree of the package (another checkout) that the variant runs."""
    head, _, sets = text.partition(":")
    name, _, tree = head.partition("@")
    if not name or (tree and not (Path(tree) / "a2cper_dist" / "__init__.py").is_file()):
        raise argparse.ArgumentTypeError(f"variant {text!r}: expected NAME[@TREE][:key=value,...], TREE a checkout")
    return name, [s for s in sets.split(",") if s], str(Path(tree).resolve()) if tree else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.learner_share", description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", type=parse_variant, action="append", default=None,
                   help="NAME[@TREE][:key=value,...]: config overrides, and TREE another checkout of the package "
                   "to run (PYTHONPATH); repeatable; default: one variant, 'shipped'")
    p.add_argument("--rounds", type=int, default=2, help="rounds; each measures every variant once (default 2)")
    p.add_argument("--steps", type=int, default=20_000, help="env steps of each system run (default 20000)")
    p.add_argument("--skip-steps", type=int, default=5_000,
                   help="progress rows at or before this many env steps are left out (default 5000)")
    p.add_argument("--seed", type=int, default=1, help="the system runs' seed (default 1)")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/learner-share-<timestamp>.json)")
    args = p.parse_args(argv)
    variants = args.variant or [("shipped", [], None)]
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"learner-share-{stamp}.json"
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="a2cper-share-") as tmp:
        for r in range(args.rounds):
            for name, sets, tree in variants:
                before = standalone_rate(sets, tree)
                system = system_run(Path(tmp) / f"{name}-{r}", sets, args.seed, args.steps, args.skip_steps, tree)
                after = standalone_rate(sets, tree)
                rates = [a["updates_per_second"] for a in (before, after) if "updates_per_second" in a]
                alone = {"updates_per_second": statistics.mean(rates) if rates else None, "before": before,
                         "after": after}
                ratio = None
                if alone["updates_per_second"] and system.get("updates_per_second"):
                    ratio = round(system["updates_per_second"] / alone["updates_per_second"], 3)
                results.append({"round": r, "variant": name, "sets": sets, "tree": tree, "standalone": alone,
                                "system": system, "ratio": ratio})
                print(f"round {r} {name}: alone {alone.get('updates_per_second', alone.get('error'))} "
                      f"system {system.get('updates_per_second', system.get('error'))} ratio {ratio} "
                      f"CPU ms/update {system.get('cpu_ms_per_update_after_skip')}", flush=True)
    print(f"\n{'variant':<16}{'round':>6}{'alone':>9}{'system':>9}{'ratio':>8}{'busy':>7}{'cores':>7}")
    for row in results:
        s, a = row["system"], row["standalone"]
        print(f"{row['variant']:<16}{row['round']:>6}{a.get('updates_per_second', 0) or 0:>9.1f}"
              f"{s.get('updates_per_second') or 0:>9.1f}{row['ratio'] or 0:>8.2f}"
              f"{s.get('learner_busy_fraction') or 0:>7.2f}{s.get('cores_busy') or 0:>7.2f}")
    print(f"goal: ratio >= {GOAL}")
    doc = {"timestamp": stamp, "argv": sys.argv[1:], "config": str(CONFIG.relative_to(ROOT)), "steps": args.steps,
           "skip_steps": args.skip_steps, "seed": args.seed, "goal": GOAL, "results": results,
           "load_average": list(psutil.getloadavg()), "cpu_count": psutil.cpu_count()}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"JSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
