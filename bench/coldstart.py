"""A new machine's first run against the next one: training seconds with an empty inductor cache, then warm.

    python -m bench.coldstart                              # the default config: cold, then warm
    python -m bench.coldstart --variants default,eager     # several ways, each cold then warm
    python -m bench.coldstart --steps 15000 --seed 1 --out /tmp/coldstart.json

Each run is the real command, ``python -m a2cper_dist.launch --workers 2 --seed S --total-env-steps N
--no-early-stop`` in a fresh process (embedded Ray, checkpoints and metrics off), so every run does
the same work. Per variant a new, empty ``TORCHINDUCTOR_CACHE_DIR`` (under a temp folder; inductor
puts its precompiled headers there too) serves first the cold run, then the warm run, which finds
the cache the cold one left. Figures come from the run directory's ``summary.json``:
``train_seconds`` (first env step to the end), ``startup_seconds``, updates/s and the learner's
compile status. Goal (issue 21, item 1): cold / warm train seconds <= 1.15. The runs of one
invocation go one after the other on the same machine; compare ratios, not seconds, across days.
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

BENCH_DIR = Path(__file__).resolve().parent
GOAL = 1.15
RUN_TIMEOUT_S = 900
VARIANTS: dict[str, tuple[list[str], dict[str, str]]] = {
    "default": ([], {}),
    "parallel-compiles": ([], {"A2CPER_COMPILE_SERIAL": "0"}),
    "eager": (["learner.compile=eager"], {}),
    "compile-threads-1": ([], {"TORCHINDUCTOR_COMPILE_THREADS": "1"}),
    "compile-threads-2": ([], {"TORCHINDUCTOR_COMPILE_THREADS": "2"}),
    "compile-not-niced": ([], {"A2CPER_COMPILE_NICE": "0"}),
}
"""name -> (``--set`` overrides, environment variables) of each way tried."""


def run_once(seed: int, steps: int, overrides: list[str], env: dict[str, str], run_dir: Path) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "a2cper_dist.launch", "--workers", "2", "--seed", str(seed),
           "--total-env-steps", str(steps), "--no-early-stop", "--run-dir", str(run_dir), "--metrics-port", "0",
           "--set", "checkpoint.every_seconds=0", *(a for o in overrides for a in ("--set", o))]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=RUN_TIMEOUT_S, env={**os.environ, **env})
    wall = time.perf_counter() - t0
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {"error": (proc.stderr or proc.stdout).strip().splitlines()[-3:], "process_seconds": round(wall, 1)}
    return {"train_seconds": s["train_seconds"], "startup_seconds": s.get("startup_seconds"),
            "wall_seconds": s["wall_seconds"], "env_steps": s["env_steps"], "updates": s["updates"],
            "updates_per_second": s["updates_per_second"], "compile": s.get("learner_compile"),
            "eval_return_mean": s["eval_return_mean"], "process_seconds": round(wall, 1)}


def cold_and_warm(name: str, seed: int, steps: int, tmp: Path, echo: Any) -> dict[str, Any]:
    overrides, env = VARIANTS[name]
    cache = tmp / f"inductor-{name}"
    cache.mkdir()
    out: dict[str, Any] = {"overrides": overrides, "env": env}
    for phase in ("cold", "warm"):
        out[phase] = run_once(seed, steps, overrides, {**env, "TORCHINDUCTOR_CACHE_DIR": str(cache)},
                              tmp / f"{name}-{phase}")
        echo(f"{name} {phase}: {out[phase]}")
    cold, warm = out["cold"].get("train_seconds"), out["warm"].get("train_seconds")
    out["cold_over_warm"] = round(cold / warm, 3) if cold and warm else None
    return out


def table(results: dict[str, dict[str, Any]]) -> str:
    head = (f"{'variant':<20} {'cold train s':>12} {'warm train s':>12} {'cold/warm':>9} {'goal':>4}  "
            f"{'cold upd/s':>10} {'warm upd/s':>10}  compile (cold | warm)")
    lines = [head, "-" * len(head)]
    for name, r in results.items():
        c, w = r["cold"], r["warm"]
        ratio = r["cold_over_warm"]
        lines.append(f"{name:<20} {c.get('train_seconds', '-')!s:>12} {w.get('train_seconds', '-')!s:>12} "
                     f"{ratio if ratio is not None else '-'!s:>9} {'met' if ratio and ratio <= GOAL else 'no':>4}  "
                     f"{c.get('updates_per_second', '-')!s:>10} {w.get('updates_per_second', '-')!s:>10}  "
                     f"{c.get('compile') or c.get('error')} | {w.get('compile') or w.get('error')}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.coldstart", description=__doc__.split("\n")[0])
    p.add_argument("--variants", default="default", help=f"comma-separated, of: {', '.join(VARIANTS)}")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--steps", type=int, default=15_000, help="env-step budget of each run (default 15000)")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/coldstart-<timestamp>.json)")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.variants.split(",") if n.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or not names:
        print(f"error: unknown variant(s) {', '.join(unknown) or '(none)'}; expected of: {', '.join(VARIANTS)}",
              file=sys.stderr)
        return 2
    if args.steps < 2_000:
        print(f"error: --steps must be >= 2000 (the replay's min_size is 1000), got {args.steps}", file=sys.stderr)
        return 2

    def echo(line: str) -> None:
        print(f"  {line}", file=sys.stderr, flush=True)

    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"coldstart-{stamp}.json"
    with tempfile.TemporaryDirectory(prefix="a2cper-coldstart-") as tmp:
        results = {name: cold_and_warm(name, args.seed, args.steps, Path(tmp), echo) for name in names}
    print(table(results))
    print(f"goal: cold / warm train seconds <= {GOAL}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"timestamp": stamp, "argv": sys.argv[1:], "seed": args.seed, "steps": args.steps,
                               "cpu_count": os.cpu_count(), "goal": GOAL, "variants": results}, indent=2) + "\n")
    print(f"JSON: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
