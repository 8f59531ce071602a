"""Steps and seconds to solve each env, per seed, with the real launcher (``--workers 2``).

    python -m bench.solve                                   # CartPole, Acrobot, MountainCar x seeds 0 1 2
    python -m bench.solve --envs CartPole-v1 --seeds 0,1,2 --out bench/results/solve.json

Each run is ``python -m a2cper_dist.launch --env ENV --seed S --workers 2`` in a subprocess, with
the env's config file; the table reads the runs' summary.json. Runs go one at a time, so each
has the machine to itself. Prints a table and writes JSON (every summary, plus the medians).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
TARGETS = {"CartPole-v1": (25_000, 60.0), "Acrobot-v1": (50_000, None), "MountainCar-v0": (60_000, None)}


def run_one(env_id: str, seed: int, workers: int, run_dir: Path, extra: list[str]) -> dict:
    cmd = [sys.executable, "-m", "a2cper_dist.launch", "--env", env_id, "--seed", str(seed), "--workers",
           str(workers), "--metrics-port", "0", "--run-dir", str(run_dir), *extra]
    t0 = time.time()
    proc = subprocess.run(cmd, cwd=BENCH_DIR.parent, capture_output=True, text=True)
    if proc.returncode != 0:
        return {"env_id": env_id, "seed": seed, "error": proc.stderr.strip().splitlines()[-1:], "solved": False,
                "wall_seconds": round(time.time() - t0, 1)}
    return json.loads((run_dir / "summary.json").read_text())


def median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.solve", description=__doc__.splitlines()[0])
    p.add_argument("--envs", default=",".join(TARGETS), help="comma-separated env ids")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    p.add_argument("--workers", type=int, default=2, help="env workers (default 2)")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="passed to the launcher")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/solve-<timestamp>.json)")
    args = p.parse_args(argv)
    extra = [x for o in args.overrides for x in ("--set", o)]
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"solve-{time.strftime('%Y%m%d-%H%M%S')}.json"
    runs, rows = [], []
    with tempfile.TemporaryDirectory(prefix="a2cper-solve-") as tmp:
        for env_id in args.envs.split(","):
            for seed in [int(s) for s in args.seeds.split(",")]:
                s = run_one(env_id, seed, args.workers, Path(tmp) / f"{env_id}-{seed}", extra)
                runs.append(s)
                line = (f"{env_id:16s} seed {seed}  solved {str(s.get('solved')):5s}  "
                        f"steps {s.get('solved_at_env_steps')}  seconds {s.get('solved_at_seconds')}  "
                        f"eval {s.get('eval_return_mean')}  steps/s {s.get('env_steps_per_second')}  "
                        f"updates/s {s.get('updates_per_second')}")
                print(line, file=sys.stderr, flush=True)
    for env_id in args.envs.split(","):
        env_runs = [r for r in runs if r["env_id"] == env_id]
        solved = [r for r in env_runs if r.get("solved")]
        steps_target, seconds_target = TARGETS.get(env_id, (None, None))
        rows.append({
            "env_id": env_id, "seeds": len(env_runs), "solved": len(solved),
            "median_steps": (median([r["solved_at_env_steps"] for r in solved])
                             if len(solved) == len(env_runs) else None),
            "median_seconds": (median([r["solved_at_seconds"] for r in solved])
                               if len(solved) == len(env_runs) else None),
            "steps": [r.get("solved_at_env_steps") for r in env_runs],
            "seconds": [r.get("solved_at_seconds") for r in env_runs],
            "target_steps": steps_target, "target_seconds": seconds_target,
            "env_steps_per_second": median([r["env_steps_per_second"] for r in env_runs
                                            if "env_steps_per_second" in r]),
            "updates_per_second": median([r["updates_per_second"] for r in env_runs if "updates_per_second" in r]),
        })
    print(f"{'env':16s} {'solved':>7s} {'median steps':>13s} {'median s':>9s} {'per seed (steps / s)':s}")
    for r in rows:
        per_seed = ", ".join(f"{st} / {se}" for st, se in zip(r["steps"], r["seconds"]))
        print(f"{r['env_id']:16s} {r['solved']}/{r['seeds']:<5d} {str(r['median_steps']):>13s} "
              f"{str(r['median_seconds']):>9s} {per_seed}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows, "runs": runs}, indent=2) + "\n")
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
