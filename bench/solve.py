"""Steps and seconds to solve each env, per seed, with the real launcher (``--workers 2``).

    python -m bench.solve                                   # CartPole, Acrobot, MountainCar x seeds 0 1 2
    python -m bench.solve --envs CartPole-v1 --seeds 0,1,2 --out bench/results/solve.json
    python -m bench.solve --envs a2cper_dist.research.latency_env:LatencyCartPole-v1 --workers 1,4,16 \
        --config configs/cartpole.yaml --set learner.replay_ratio=0.25   # wall time to solve against workers

    python -m bench.solve --envs a2cper_dist.research.latency_env:LatencyCartPole-v1 --workers 1,4,16 \
        --rllib 1,4,16 --rllib-python .rllib-venv/bin/python ...   # and RLlib's DQN with as many env runners

Each run is ``python -m a2cper_dist.launch --env ENV --seed S --workers N`` in a subprocess, with
the env's config file (or ``--config``); the table reads the runs' summary.json. Runs go one at a
time, so each has the machine to itself: seed by seed and, within a seed, every env and every worker
count in turn (so a drift in the machine's load shifts every env and count alike, and two envs in one
command compare their rates: ``--envs a2cper_dist.research.distractor_env:DistractorCartPole-v1,CartPole-v1``).
With several ``--workers``, each row also gives its median seconds and env steps to solve as ratios to the
first count's row.
``--rllib`` adds the peer after our counts of each seed: RLlib's DQN with its tuned CartPole settings and that many
env runners (``bench/peers/rllib_dqn.py solve``: the same greedy 20-episode criterion every 2,500 env steps, the
budget ``run.total_env_steps`` if set, else 100k), from a venv with ``ray[rllib]`` (bench/README.md); its rows have
``who`` ``rllib-dqn`` and its env runners as ``workers``, its ratios to our first count's row.
Prints a table and writes JSON (every summary, plus the medians).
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
TARGETS = {"CartPole-v1": (25_000, 60.0), "Acrobot-v1": (50_000, None), "MountainCar-v0": (60_000, None),
           "a2cper_dist.research.distractor_env:DistractorCartPole-v1": (20_000, None)}  # issue 19's wide goal


def run_one(env_id: str, seed: int, workers: int, run_dir: Path, extra: list[str]) -> dict:
    cmd = [sys.executable, "-m", "a2cper_dist.launch", "--env", env_id, "--seed", str(seed), "--workers",
           str(workers), "--metrics-port", "0", "--run-dir", str(run_dir), *extra]
    t0 = time.time()
    proc = subprocess.run(cmd, cwd=BENCH_DIR.parent, capture_output=True, text=True)
    if proc.returncode != 0:
        return {"env_id": env_id, "seed": seed, "error": proc.stderr.strip().splitlines()[-1:], "solved": False,
                "wall_seconds": round(time.time() - t0, 1)}
    return json.loads((run_dir / "summary.json").read_text())


def run_rllib(env_id: str, seed: int, runners: int, max_env_steps: int, python: str) -> dict:
    """One ``rllib_dqn.py solve`` run, as a row of the same keys as our summaries."""
    cmd = [python, str(BENCH_DIR / "peers" / "rllib_dqn.py"), "solve", "--env", env_id.split(":")[-1], "--runners",
           str(runners), "--seed", str(seed), "--max-env-steps", str(max_env_steps)]
    t0 = time.time()
    proc = subprocess.run(cmd, cwd=BENCH_DIR.parent, capture_output=True, text=True)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1:], "solved": False,
                "wall_seconds": round(time.time() - t0, 1)}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    steps = out.get("solved_at_env_steps") or out.get("env_steps")
    seconds = out.get("solved_at_seconds") or out.get("seconds")
    return {**out, "env_steps_per_second": round(steps / seconds, 1) if steps and seconds else None,
            "eval_return_mean": out["evals"][-1][1] if out.get("evals") else None}


def budget_of(overrides: list[str]) -> int:
    """``run.total_env_steps`` from the ``--set`` overrides, else the peer's default budget."""
    for o in overrides:
        key, _, value = o.partition("=")
        if key.strip() == "run.total_env_steps":
            return int(value)
    return 100_000


def median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.solve", description=__doc__.splitlines()[0])
    p.add_argument("--envs", default="CartPole-v1,Acrobot-v1,MountainCar-v0", help="comma-separated env ids")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    p.add_argument("--workers", default="2", help="env workers: a count, or comma-separated counts (default 2)")
    p.add_argument("--config", default=None, help="config file for every run (default: the env's own)")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="passed to the launcher")
    p.add_argument("--rllib", default="", help="env-runner counts of RLlib's DQN, run after our counts of each "
                   "seed (default: none)")
    p.add_argument("--rllib-python", default=sys.executable,
                   help="the interpreter of a venv with ray[rllib] and this package (default: this one)")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/solve-<timestamp>.json)")
    args = p.parse_args(argv)
    extra = [*(["--config", args.config] if args.config else []), *(x for o in args.overrides for x in ("--set", o))]
    try:
        counts = [int(w) for w in args.workers.split(",")]
        seeds = [int(s) for s in args.seeds.split(",")]
        peers = [int(r) for r in args.rllib.split(",") if r]
        if min(counts + peers) < 1:
            raise ValueError
    except ValueError:
        p.error(f"--workers, --seeds and --rllib take comma-separated integers (counts >= 1), got "
                f"{args.workers!r}, {args.seeds!r}, {args.rllib!r}")
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"solve-{time.strftime('%Y%m%d-%H%M%S')}.json"
    entries = [*((c, "a2cper") for c in counts), *((r, "rllib-dqn") for r in peers)]
    """(workers or env runners, who): each seed runs every entry in this order."""
    runs, rows = [], []
    with tempfile.TemporaryDirectory(prefix="a2cper-solve-") as tmp:
        for seed, env_id in ((sd, e) for sd in seeds for e in args.envs.split(",")):
            for workers, who in entries:
                if who == "a2cper":
                    s = {**run_one(env_id, seed, workers, Path(tmp) / f"{env_id}-{seed}-{workers}", extra),
                         "workers": workers}
                else:
                    s = {**run_rllib(env_id, seed, workers, budget_of(args.overrides), args.rllib_python),
                         "workers": workers}
                s.update(env_id=env_id, seed=seed, who=who)
                runs.append(s)
                line = (f"{env_id:16s} seed {seed}  {who} {workers}  solved {str(s.get('solved')):5s}  "
                        f"steps {s.get('solved_at_env_steps')}  seconds {s.get('solved_at_seconds')}  "
                        f"eval {s.get('eval_return_mean')}  steps/s {s.get('env_steps_per_second')}  "
                        f"updates/s {s.get('updates_per_second')}")
                print(line, file=sys.stderr, flush=True)
    for env_id, workers, who in ((e, w, who) for e in args.envs.split(",") for w, who in entries):
        env_runs = [r for r in runs if r["env_id"] == env_id and r["workers"] == workers and r["who"] == who]
        solved = [r for r in env_runs if r.get("solved")]
        steps_target, seconds_target = TARGETS.get(env_id, (None, None))
        rows.append({
            "env_id": env_id, "who": who, "workers": workers, "seeds": len(env_runs), "solved": len(solved),
            "median_steps": (median([r["solved_at_env_steps"] for r in solved])
                             if len(solved) == len(env_runs) else None),
            "median_seconds": (median([r["solved_at_seconds"] for r in solved])
                               if len(solved) == len(env_runs) else None),
            "steps": [r.get("solved_at_env_steps") for r in env_runs],
            "seconds": [r.get("solved_at_seconds") for r in env_runs],
            "target_steps": steps_target, "target_seconds": seconds_target,
            "env_steps_per_second": median([r["env_steps_per_second"] for r in env_runs
                                            if r.get("env_steps_per_second") is not None]),
            "updates_per_second": median([r["updates_per_second"] for r in env_runs
                                          if r.get("updates_per_second") is not None]),
        })
    relative_to_first(rows)
    width = max([16, *(len(r["env_id"].split(":")[-1]) for r in rows)])  # the id without its module, whole
    print(f"{'env':{width}s} {'who':9s} {'workers':>7s} {'solved':>7s} {'median steps':>13s} {'median s':>9s} "
          f"{'s ratio':>8s} {'steps ratio':>11s} {'per seed (steps / s)':s}")
    for r in rows:
        per_seed = ", ".join(f"{st} / {se}" for st, se in zip(r["steps"], r["seconds"]))
        print(f"{r['env_id'].split(':')[-1]:{width}s} {r['who']:9s} {r['workers']:>7d} {r['solved']}/{r['seeds']:<5d} "
              f"{str(r['median_steps']):>13s} {str(r['median_seconds']):>9s} "
              f"{str(r.get('seconds_ratio')):>8s} {str(r.get('steps_ratio')):>11s} {per_seed}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"command": " ".join(sys.argv), "rows": rows, "runs": runs}, indent=2) + "\n")
    print(f"results: {out}")
    return 0


def relative_to_first(rows: list[dict]) -> None:
    """Each row's median seconds and env steps to solve as ratios to its env's first worker count (None where
    either side has an unsolved seed)."""
    first: dict[str, dict] = {}
    for r in rows:
        base = first.setdefault(r["env_id"], r)
        for key, ratio in (("median_seconds", "seconds_ratio"), ("median_steps", "steps_ratio")):
            r[ratio] = round(r[key] / base[key], 3) if r[key] and base[key] else None


if __name__ == "__main__":
    sys.exit(main())
