"""Time to solve an env: ``python -m a2cper_dist.launch --workers 2`` against SB3's zoo-tuned DQN (PPO on MiniGrid).

    python -m bench.race                          # CartPole-v1: seeds 0-5 for a2cper_dist, 0-2 for SB3
    python -m bench.race --seeds 0,1,2 --sb3-seeds 0,1,2 --set learner.replay_ratio=1.0
    python -m bench.race --env LunarLander-v3     # seeds 0-2 a side, 200k env steps each
    python -m bench.race --env MiniGrid-DoorKey-5x5-v0   # seeds 0-2 a side, 100k env steps each, against PPO
    python -m bench.race --no-sb3                 # without stable-baselines3
    python -m bench.race --no-a2cper --sb3-seeds 3  # the peer alone
    python -m bench.race --config configs/cartpole-tuned.yaml --sb3-seeds 0,1,2,3,4,5 --cold-cache

One run after the other, nothing else of the benchmark running meanwhile, seed by seed (a2cper_dist's
seed 0, SB3's seed 0, then seed 1, ...), so that the two sides of a seed meet the same machine and a
race cut short still has seeds both sides ran; the JSON is rewritten after every run. Each
a2cper_dist run is the real command in a fresh process (embedded Ray, its start-up included) with the
env's ``configs/`` file; its figures come from the run directory's ``summary.json``:
``solved_at_seconds`` counts from the launch of the command, evaluations included. SB3 runs
``bench/peers/sb3_dqn_zoo.py`` (the peer's own protocol: greedy evaluation over 20 episodes every
2,500 steps, the same episodes as ours; its training seconds exclude those evaluations, and its
seconds with them are recorded too). ``--cold-cache`` gives our runs an inductor cache that starts empty, so
the first of them compiles as on a new machine and the later ones find what it left. Both sides get the env's
budget (``BUDGETS``) and stop at the first evaluation that reaches the env's reward threshold. The table gives
both medians and their ratios; JSON goes to ``bench/results/``.

MiniGrid-DoorKey-5x5-v0 races ``configs/minigrid-doorkey.yaml`` (its env id registers the env with the solve
threshold of ``bench/peers/doorkey.py``, MiniGrid giving none) against ``bench/peers/sb3_ppo_zoo.py`` (the zoo's
PPO settings), which gets that threshold and the config's evaluation interval on its command line.
``a2cper_dist.research.distractor_env:DistractorCartPole-v1`` (CartPole's 4 features among 60 of noise) races
``configs/distractorcartpole.yaml`` against SB3's DQN with the zoo's CartPole settings (the zoo has none of its own).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
PEER = BENCH_DIR / "peers" / "sb3_dqn_zoo.py"
PPO_PEER = BENCH_DIR / "peers" / "sb3_ppo_zoo.py"
DOORKEY = "MiniGrid-DoorKey-5x5-v0"
DISTRACTOR = "a2cper_dist.research.distractor_env:DistractorCartPole-v1"  # issue 19's 64 features, 4 of them CartPole's
# The peer each env races against (SB3's DQN unless named here), and the a2cper_dist config file and env id of an
# env whose config is not configs/<env>.yaml.
PEERS = {DOORKEY: PPO_PEER}
CONFIGS = {DOORKEY: BENCH_DIR.parent / "configs" / "minigrid-doorkey.yaml"}
# Env steps a side gets: CartPole's is the zoo's own; LunarLander's is issue 19's goal (solved within 200k),
# twice the zoo's 100k for SB3 (whose exploration schedule stays the zoo's, in env steps).
# DoorKey's is the zoo's PPO budget (n_timesteps 1e5).
# The distractor env's is CartPole's.
BUDGETS = {"CartPole-v1": 50_000, "LunarLander-v3": 200_000, DOORKEY: 100_000, DISTRACTOR: 50_000}
# Default seeds (a2cper_dist, SB3) and the longest a run may take before it is stopped (seconds).
SEEDS = {"CartPole-v1": ("0,1,2,3,4,5", "0,1,2"), "LunarLander-v3": ("0,1,2", "0,1,2"), DOORKEY: ("0,1,2", "0,1,2"),
         DISTRACTOR: ("0,1,2", "0,1,2")}
RUN_TIMEOUT_S = {"CartPole-v1": 900, "LunarLander-v3": 3600, DOORKEY: 3600, DISTRACTOR: 1800}
STOP_GRACE_S = 60


def run_bounded(cmd: list[str], timeout: float,
                env: dict[str, str] | None = None) -> tuple[subprocess.CompletedProcess, bool]:
    """Run ``cmd``; past ``timeout``, SIGTERM it (the launcher then writes its summary and stops Ray), then kill.

    Returns the finished process and whether it timed out.
    """
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        out, err = proc.communicate(timeout=timeout)
        return subprocess.CompletedProcess(cmd, proc.returncode, out, err), False
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)
        try:
            out, err = proc.communicate(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        return subprocess.CompletedProcess(cmd, proc.returncode, out, err), True


def parse_seeds(text: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds must be integers separated by commas, got {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError("at least one seed")
    return seeds


def last_line(proc: subprocess.CompletedProcess, timed_out: bool, timeout: float) -> list[str]:
    if timed_out:
        return [f"stopped after {timeout:.0f} s (--run-timeout)"]
    return (proc.stderr or proc.stdout or "").strip().splitlines()[-1:]


def eval_curve(run_dir: Path, column: str = "eval_return_mean") -> list[list[float]]:
    """[env steps, mean greedy return] of every evaluation of a run (its progress.csv): a race cut short
    compares the sides at the env steps both reached. With ``column="train_return_mean"``, the training
    curve (the mean return of the episodes acted in each progress row), which the run directory, removed at
    the race's end, would otherwise take with it."""
    try:
        rows = list(csv.DictReader((run_dir / "progress.csv").open()))
    except OSError:
        return []
    points = [[int(r["env_steps"]), round(float(r[column]), 2)] for r in rows if r.get(column)]
    return [p for p in points if p[1] == p[1]]  # no NaN (a row before any episode ended)


def a2cper_config(env_id: str) -> Path | None:
    """The a2cper_dist config file a race's runs use: ``CONFIGS``' own, else the launcher's ``configs/<env>.yaml``."""
    from a2cper_dist.launch import default_config_file

    return CONFIGS.get(env_id) or default_config_file(env_id)


def peer_args(env_id: str, seed: int) -> list[str]:
    """The peer's command line: its script, env, seed and budget; for DoorKey also the solve threshold and the
    evaluation interval of a2cper_dist's config, so that both sides are held to the same criterion and schedule."""
    args = [str(PEERS.get(env_id, PEER)), env_id, str(seed), str(BUDGETS[env_id])]
    if env_id == DOORKEY:
        from a2cper_dist import config
        from bench.peers.doorkey import THRESHOLD

        path = a2cper_config(env_id)
        assert path is not None
        args += [str(THRESHOLD), str(config.load(path).eval.every_env_steps)]
    return args


def run_ours(env_id: str, seed: int, workers: int, overrides: list[str], tmp: Path, timeout: float,
             config_file: Path | None = None, env: dict[str, str] | None = None) -> dict[str, Any]:
    """One a2cper_dist run (with ``config_file`` instead of the env's own, and ``env`` as its environment, when
    given); one that leaves no summary (Ray's start-up failed: it does on an overloaded machine) is started once
    more, its first error kept."""
    first_error = None
    for attempt in (1, 2):
        run_dir = tmp / f"a2cper-{seed}-{attempt}"
        path = config_file or CONFIGS.get(env_id)
        cmd = [sys.executable, "-m", "a2cper_dist.launch", *(("--config", str(path)) if path else ("--env", env_id)),
               "--workers", str(workers),
               "--seed", str(seed), "--total-env-steps", str(BUDGETS[env_id]), "--run-dir", str(run_dir),
               "--metrics-port", "0", "--set", "checkpoint.every_seconds=0",
               *(a for o in overrides for a in ("--set", o))]
        t0 = time.perf_counter()
        proc, timed_out = run_bounded(cmd, timeout, env)
        wall = round(time.perf_counter() - t0, 1)
        try:
            s = json.loads((run_dir / "summary.json").read_text())
            break
        except (OSError, ValueError):
            error = last_line(proc, timed_out, timeout)
            if timed_out or first_error is not None:
                return {"seed": seed, "error": error, "first_error": first_error, "process_seconds": wall}
            first_error = error
    return {"seed": seed, "solved": s["solved"], "timed_out": timed_out, "attempts": attempt,
            "first_error": first_error, "solved_at_env_steps": s["solved_at_env_steps"],
            "seconds_to_solve": s["solved_at_seconds"], "startup_seconds": s.get("startup_seconds"),
            "updates": s["updates"], "env_steps": s["env_steps"], "updates_per_second": s["updates_per_second"],
            "env_steps_per_second": s["env_steps_per_second"], "last_eval": s["eval_return_mean"],
            "compile": s.get("learner_compile"), "process_seconds": wall, "evals": eval_curve(run_dir),
            "train_returns": eval_curve(run_dir, "train_return_mean")}


def run_sb3(env_id: str, seed: int, timeout: float) -> dict[str, Any]:
    t0 = time.perf_counter()
    proc, timed_out = run_bounded([sys.executable, *peer_args(env_id, seed)], timeout)
    wall = round(time.perf_counter() - t0, 1)
    lines = [line for line in (proc.stdout or "").splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"seed": seed, "error": last_line(proc, timed_out, timeout), "process_seconds": wall}
    r = json.loads(lines[-1])
    return {"seed": seed, "peer": r.get("peer"), "solved": r["solved"], "timed_out": timed_out,
            "env_steps": r.get("env_steps"),
            "solved_at_env_steps": r["solved_at_env_steps"], "seconds_to_solve": r["train_seconds_to_solve"],
            "seconds_to_solve_with_evals": r.get("seconds_to_solve_with_evals"), "last_eval": r["last_eval"],
            "process_seconds": wall, "evals": r.get("evals")}


def race_order(seeds: list[int], sb3_seeds: list[int]) -> list[tuple[str, int]]:
    """Seed by seed, a2cper_dist first: [("a2cper_dist", 0), ("sb3", 0), ("a2cper_dist", 1), ...]."""
    return [(who, seed) for seed in sorted(set(seeds) | set(sb3_seeds))
            for who, mine in (("a2cper_dist", seeds), ("sb3", sb3_seeds)) if seed in mine]


def median_of(rows: list[dict[str, Any]], key: str) -> float | None:
    """Median over the runs; an unsolved run counts as infinitely slow (so it cannot improve the median)."""
    values = [r.get(key) if r.get("solved") else float("inf") for r in rows]
    return statistics.median(values) if values else None


def summarize(ours: list[dict[str, Any]], sb3: list[dict[str, Any]], common: list[int]) -> dict[str, Any]:
    ours_c = [r for r in ours if r["seed"] in common]
    sb3_c = [r for r in sb3 if r["seed"] in common]
    out: dict[str, Any] = {"common_seeds": common,
                           "a2cper_median_seconds": median_of(ours_c, "seconds_to_solve"),
                           "a2cper_median_env_steps": median_of(ours_c, "solved_at_env_steps"),
                           "a2cper_all_solved_within_budget": all(r.get("solved") for r in ours) if ours else None,
                           "a2cper_seeds": [r["seed"] for r in ours]}
    if sb3_c:
        out["sb3_median_train_seconds"] = median_of(sb3_c, "seconds_to_solve")
        out["sb3_median_env_steps"] = median_of(sb3_c, "solved_at_env_steps")
        for a, b, name in (("a2cper_median_seconds", "sb3_median_train_seconds", "seconds_ratio"),
                           ("a2cper_median_env_steps", "sb3_median_env_steps", "env_steps_ratio")):
            out[name] = out[a] / out[b] if out[a] is not None and out[b] not in (None, 0, float("inf")) else None
    return out


def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "inf" if v == float("inf") else f"{v:,.1f}"
    return f"{v:,}" if isinstance(v, int) else str(v)


def table(ours: list[dict[str, Any]], sb3: list[dict[str, Any]], summary: dict[str, Any], budget: int) -> str:
    head = ("who", "seed", "solved", "env steps to solve", "seconds to solve", "start-up s", "updates/s", "process s")
    rows = [("a2cper_dist", r["seed"], r.get("solved"), r.get("solved_at_env_steps"), r.get("seconds_to_solve"),
             r.get("startup_seconds"), r.get("updates_per_second"), r.get("process_seconds")) for r in ours]
    rows += [(r.get("peer") or "sb3", r["seed"], r.get("solved"), r.get("solved_at_env_steps"),
              r.get("seconds_to_solve"), None, None, r.get("process_seconds")) for r in sb3]
    cells = [[fmt(c) for c in row] for row in [head, *rows]]
    widths = [max(len(c[i]) for c in cells) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(row, widths))) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    s = summary
    lines.append("")
    lines.append(f"seeds {s['common_seeds']}: a2cper_dist median {fmt(s['a2cper_median_seconds'])} s from launch, "
                 f"{fmt(s['a2cper_median_env_steps'])} env steps")
    if "sb3_median_train_seconds" in s:
        ratio = lambda v: "-" if v is None else f"{v:.2f}x"  # noqa: E731
        lines.append(f"               sb3 median {fmt(s['sb3_median_train_seconds'])} training s, "
                     f"{fmt(s['sb3_median_env_steps'])} env steps; ratio a2cper/sb3: seconds "
                     f"{ratio(s['seconds_ratio'])}, env steps {ratio(s['env_steps_ratio'])}")
    lines.append(f"every a2cper_dist seed {s['a2cper_seeds']} solved within {budget:,} env steps: "
                 f"{fmt(s['a2cper_all_solved_within_budget'])}")
    return "\n".join(lines)


def common_seeds(ours: list[dict[str, Any]], sb3: list[dict[str, Any]]) -> list[int]:
    """The seeds both sides ran (one side's alone when the other ran none): what the medians compare."""
    mine, theirs = [r["seed"] for r in ours], [r["seed"] for r in sb3]
    return sorted(set(mine) & set(theirs)) if mine and theirs else mine or theirs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.race", description=__doc__.splitlines()[0])
    p.add_argument("--env", default="CartPole-v1", choices=sorted(BUDGETS), help="the env (default CartPole-v1)")
    p.add_argument("--seeds", type=parse_seeds, default=None,
                   help="a2cper_dist seeds (default 0-5 on CartPole, 0-2 on LunarLander: each must solve within "
                        "the budget)")
    p.add_argument("--sb3-seeds", type=parse_seeds, default=None,
                   help="SB3 seeds (default 0-2); medians are compared over the seeds both ran")
    p.add_argument("--no-sb3", action="store_true", help="skip SB3 (needs stable-baselines3)")
    p.add_argument("--no-a2cper", action="store_true", help="skip a2cper_dist's runs: the peer alone")
    p.add_argument("--workers", type=int, default=2, help="a2cper_dist env workers (default 2)")
    p.add_argument("--config", default=None, metavar="PATH",
                   help="the a2cper_dist runs' config file instead of the env's own (e.g. "
                        "configs/cartpole-tuned.yaml); its run.env_id must be --env")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="a config override for the a2cper_dist runs (repeatable)")
    p.add_argument("--cold-cache", action="store_true",
                   help="the a2cper_dist runs compile with an inductor cache that starts empty (a new "
                        "TORCHINDUCTOR_CACHE_DIR, kept for the race's later runs): the first run is a new machine's")
    p.add_argument("--run-timeout", type=float, default=None, metavar="SECONDS",
                   help="stop a run after this long (default 900 s on CartPole, 3600 on LunarLander); a stopped "
                        "a2cper_dist run keeps its summary, unsolved")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/race-<env>-<timestamp>.json)")
    args = p.parse_args(argv)
    if not args.no_sb3:
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            p.error("stable-baselines3 is not installed (pip install -e '.[sb3]'), or pass --no-sb3")
    env_id, budget = args.env, BUDGETS[args.env]
    timeout = args.run_timeout or RUN_TIMEOUT_S[env_id]
    if env_id.startswith("MiniGrid"):
        try:
            import minigrid  # noqa: F401
        except ImportError:
            p.error(f"{env_id} needs the minigrid package: pip install -e '.[envs]'")
    if env_id.startswith("LunarLander"):
        try:
            import Box2D  # noqa: F401
        except ImportError:
            p.error(f"{env_id} needs gymnasium's Box2D env: pip install -e '.[envs]'")
    config_file = Path(args.config) if args.config else None
    if config_file is not None:
        from a2cper_dist import config

        try:
            own = config.load(config_file).run.env_id
        except (OSError, config.ConfigError) as exc:
            p.error(f"--config {config_file}: {exc}")
        if own != env_id:
            p.error(f"--config {config_file} trains {own}, not --env {env_id}")
    if args.no_sb3 and args.no_a2cper:
        p.error("--no-sb3 and --no-a2cper leave nothing to run")
    seeds = [] if args.no_a2cper else args.seeds or parse_seeds(SEEDS[env_id][0])
    sb3_seeds = [] if args.no_sb3 else args.sb3_seeds or parse_seeds(SEEDS[env_id][1])
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = "race" if env_id == "CartPole-v1" else f"race-{env_id.split(':')[-1].split('-')[0].lower()}"
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"{name}-{stamp}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    ours: list[dict[str, Any]] = []
    sb3: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="a2cper-race-") as tmp:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(Path(tmp) / "inductor")} if args.cold_cache else None
        for who, seed in race_order(seeds, sb3_seeds):
            print(f"  {who} seed {seed} ...", file=sys.stderr, flush=True)
            if who == "sb3":
                sb3.append(run_sb3(env_id, seed, timeout))
            else:
                ours.append(run_ours(env_id, seed, args.workers, args.overrides, Path(tmp), timeout, config_file, env))
                if args.cold_cache:
                    ours[-1]["inductor_cache"] = "empty" if len(ours) == 1 else "left by the runs before"

            summary = summarize(ours, sb3, common_seeds(ours, sb3))
            doc = {"timestamp": stamp, "argv": sys.argv[1:], "env": env_id, "budget": budget,
                   "run_timeout_s": timeout, "workers": args.workers, "config": args.config,
                   "cold_cache": args.cold_cache, "overrides": args.overrides,
                   "a2cper_dist": ours, "sb3": sb3, "summary": summary}
            out.write_text(json.dumps(doc, indent=2) + "\n")
    print(table(ours, sb3, summary, budget))
    print(f"\nJSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
