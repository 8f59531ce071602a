"""Start-up: launch to the first env step, against what Ray itself needs, in alternating fresh processes.

    python -m bench.startup                 # 3 rounds
    python -m bench.startup --rounds 5 --out /tmp/startup.json

Each round runs, one after the other, each in a fresh interpreter:

- **bare Ray** (the reference): ``import ray``, ``ray.init`` embedded at 127.0.0.2 with the options the
  run's backend uses, 4 trivial actors (one per actor of a 2-worker run: replay, learner, 2 workers)
  created at once and ready. Seconds from before ``import ray`` to all ready.
- **a2cper_dist**: the real command, ``python -m a2cper_dist.launch --workers 2 --total-env-steps 2000
  --no-early-stop`` (metrics and checkpoints off); ``startup_seconds`` of its ``summary.json``: from
  the top of ``a2cper_dist.launch`` (before Ray is imported) to the first env step of any worker. Once
  as shipped (the embedded Ray started before the driver imports torch), once with
  ``A2CPER_EARLY_RAY=0`` (Ray started by the backend, after the imports, as before; ``--no-late-ray`` skips it), and
  once per ``--variant NAME@DIR``: another checkout's package (the code before a change) in the same round.
- **imports** (where the difference goes): a fresh interpreter importing what each actor process
  imports: ``ray``; ``torch``; ``a2cper_dist.runtime.actors`` (the module Ray imports in every actor
  process to find the actor classes).

Goal (issue 21, item 3): median a2cper_dist start-up <= 1.25 x median bare Ray. JSON:
``bench/results/startup-<timestamp>.json``.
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

BENCH_DIR = Path(__file__).resolve().parent
GOAL = 1.25
TIMEOUT_S = 600

BARE_RAY = """
import time
t0 = time.perf_counter()
import ray
from a2cper_dist.runtime.embedded import RAY_INIT_OPTIONS
ray.init(address="local", _node_ip_address="127.0.0.2", num_cpus=2, logging_level="warning", log_to_driver=True,
         **RAY_INIT_OPTIONS)
A = ray.remote(num_cpus=0.25)(type("A", (), {"ready": lambda self: True}))
actors = [A.remote() for _ in range(4)]
ray.get([a.ready.remote() for a in actors])
print(time.perf_counter() - t0)
ray.shutdown()
"""

IMPORT = "import time; t0 = time.perf_counter(); import {module}; print(time.perf_counter() - t0)"
IMPORTS = ("ray", "torch", "a2cper_dist.runtime.actors")


def _last_float(proc: subprocess.CompletedProcess) -> float | None:
    try:
        return float(proc.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return None


def bare_ray() -> float | None:
    """Seconds for an embedded Ray and 4 trivial actors, in a fresh interpreter (the floor under start-up)."""
    return _last_float(subprocess.run([sys.executable, "-c", BARE_RAY], capture_output=True, text=True,
                                      timeout=TIMEOUT_S))


def ours(tmp: Path, index: int, env: dict[str, str] | None = None, checkout: Path | None = None) -> dict[str, Any]:
    """One launch, from this checkout or (``checkout``) another one's package (its directory first on PYTHONPATH)."""
    run_dir = tmp / f"run-{index}"
    if checkout is not None:
        env = {**(env or {}), "PYTHONPATH": os.pathsep.join([str(checkout), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, "-m", "a2cper_dist.launch", "--workers", "2", "--total-env-steps", "2000",
           "--no-early-stop", "--run-dir", str(run_dir), "--metrics-port", "0", "--set", "checkpoint.every_seconds=0"]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, env={**os.environ, **(env or {})},
                          cwd=checkout)
    wall = time.perf_counter() - t0
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {"startup_seconds": None, "error": (proc.stderr or proc.stdout).strip().splitlines()[-3:]}
    return {"startup_seconds": s.get("startup_seconds"), "process_seconds": round(wall, 2)}


def import_seconds(module: str) -> float | None:
    return _last_float(subprocess.run([sys.executable, "-c", IMPORT.format(module=module)], capture_output=True,
                                      text=True, timeout=TIMEOUT_S))


def ratios(runs: list[dict[str, Any]], bare: list[float | None]) -> list[float | None]:
    """Each round's start-up over the bare Ray of the same round (None where either is missing)."""
    return [r["startup_seconds"] / b if r["startup_seconds"] and b else None for r, b in zip(runs, bare)]


def median(values: list[float | None]) -> float | None:
    got = [v for v in values if v is not None]
    return statistics.median(got) if got else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.startup", description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds (default 3)")
    p.add_argument("--no-imports", action="store_true", help="skip the import rows")
    p.add_argument("--no-late-ray", action="store_true", help="skip the A2CPER_EARLY_RAY=0 row")
    p.add_argument("--variant", action="append", default=[], metavar="NAME@DIR",
                   help="also launch another checkout's package in each round (a row of its own, e.g. the code "
                        "before a change: before@/path/to/checkout); repeatable")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/startup-<timestamp>.json)")
    args = p.parse_args(argv)
    if args.rounds < 1:
        print(f"error: --rounds must be >= 1, got {args.rounds}", file=sys.stderr)
        return 2
    variants = {}
    for v in args.variant:
        name, _, where = v.partition("@")
        if not name or not Path(where, "a2cper_dist").is_dir():
            print(f"error: --variant takes NAME@DIR with DIR a checkout (DIR/a2cper_dist), got {v!r}", file=sys.stderr)
            return 2
        variants[f"a2cper_dist at {name}"] = Path(where).resolve()
    rows: dict[str, list[Any]] = {"bare_ray": [], "a2cper_dist": [], "a2cper_dist_ray_after_imports": [],
                                  **{k: [] for k in variants}}
    imports: dict[str, list[float | None]] = {m: [] for m in IMPORTS}
    with tempfile.TemporaryDirectory(prefix="a2cper-startup-") as tmp:
        for i in range(args.rounds):
            rows["bare_ray"].append(bare_ray())
            rows["a2cper_dist"].append(ours(Path(tmp), 2 * i))
            if not args.no_late_ray:
                rows["a2cper_dist_ray_after_imports"].append(ours(Path(tmp), 2 * i + 1, {"A2CPER_EARLY_RAY": "0"}))
            for k, (name, where) in enumerate(variants.items()):
                rows[name].append(ours(Path(tmp), 1000 * (k + 1) + i, checkout=where))
            if not args.no_imports:
                for m in IMPORTS:
                    imports[m].append(import_seconds(m))
            print(f"  round {i + 1}: bare {rows['bare_ray'][-1]}, a2cper_dist {rows['a2cper_dist'][-1]}, "
                  + "".join(f"{name} {r[-1]}, " for name, r in rows.items() if name not in ("bare_ray", "a2cper_dist")
                            and r)
                  + f"imports {[v[-1] for v in imports.values() if v]}", file=sys.stderr, flush=True)
    bare = median(rows["bare_ray"])
    ours_s = median([r["startup_seconds"] for r in rows["a2cper_dist"]])
    late_s = median([r["startup_seconds"] for r in rows["a2cper_dist_ray_after_imports"]])
    ratio = ours_s / bare if ours_s and bare else None
    print(f"{'row':<58} {'median s':>9}")
    print(f"{'bare Ray: import ray, ray.init, 4 trivial actors ready':<58} {bare or float('nan'):>9.2f}")
    print(f"{'a2cper_dist: launch to the first env step':<58} {ours_s or float('nan'):>9.2f}")
    print(f"{'  the same, Ray started after the imports (A2CPER_EARLY_RAY=0)':<58} {late_s or float('nan'):>9.2f}")
    for m, v in imports.items():
        if v:
            print(f"{'  import ' + m + ' (fresh interpreter)':<58} {median(v) or float('nan'):>9.2f}")
    print(f"ratio a2cper_dist / bare Ray: {ratio:.2f} (goal <= {GOAL})" if ratio else "ratio: -")
    if late_s and bare:
        print(f"ratio with Ray started after the imports: {late_s / bare:.2f}")
    per_variant = {}
    for name in variants:
        v_s = median([r["startup_seconds"] for r in rows[name]])
        per_variant[name] = {"median": v_s, "ratio": v_s / bare if v_s and bare else None,
                             "ratio_per_round": ratios(rows[name], rows["bare_ray"])}
        print(f"{name}: median {v_s}, ratio {per_variant[name]['ratio']}")
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"startup-{stamp}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"timestamp": stamp, "argv": sys.argv[1:], "cpu_count": os.cpu_count(), "goal": GOAL,
                               "rounds": rows, "imports": imports,
                               "medians": {"bare_ray": bare, "a2cper_dist": ours_s,
                                           "a2cper_dist_ray_after_imports": late_s,
                                           **{f"import {m}": median(v) for m, v in imports.items()}},
                               "ratio": ratio, "ratio_ray_after_imports": late_s / bare if late_s and bare else None,
                               "ratio_per_round": ratios(rows["a2cper_dist"], rows["bare_ray"]),
                               "variants": per_variant},
                              indent=2) + "\n")
    print(f"JSON: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
