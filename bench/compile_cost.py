"""Where a cold compile of the learner goes: per compiled twin, its seconds, its Python CPU and its C++ builds.

    python -m bench.compile_cost                       # the CartPole config, an empty inductor cache: ~1-2 minutes
    python -m bench.compile_cost --set learner.batch_size=256 --warm

Builds the CartPole config's ``Learner`` with ``learner.compile=blocking`` in a fresh interpreter whose
``TORCHINDUCTOR_CACHE_DIR`` is a new empty folder (``--warm``: a second interpreter then compiles again with the
cache the first left). Per twin (``loss``, ``targets``): wall seconds, the Python CPU seconds of the compiling
process (the C++ compilers are its children and not counted there), and inductor's C++ builds
(``cpp_builder.CppBuilder.build``): how many and their seconds. Then the compiled update's rate on random
batches. The precompiled header inductor builds once per machine lives outside the cache folder and is kept.
JSON: ``bench/results/compile-cost-<timestamp>.json``.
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
CONFIG = BENCH_DIR.parent / "configs" / "cartpole.yaml"

PROBE = """
import json, sys, time
import numpy as np, torch
from torch._inductor import cpp_builder
from a2cper_dist import config as config_mod
from a2cper_dist.nn import compiled
from a2cper_dist.runtime.learner import Learner
from bench.run import NUM_ACTIONS, OBS_DIM, random_sampled_batch

builds, spans = [], {}
build = cpp_builder.CppBuilder.build
def timed_build(self, *a, **k):
    t = time.perf_counter()
    try:
        return build(self, *a, **k)
    finally:
        builds.append((t, time.perf_counter() - t))
cpp_builder.CppBuilder.build = timed_build
compile_now = compiled.Compiled._compile_now
def timed_compile(self, *a):
    t, c = time.perf_counter(), time.process_time()
    compile_now(self, *a)
    spans[self.name] = (t, time.perf_counter(), time.process_time() - c, self.status())
compiled.Compiled._compile_now = timed_compile

cfg = config_mod.load(sys.argv[1], ["learner.compile=blocking", *sys.argv[2:]])
learner = Learner(cfg, obs_dim=OBS_DIM, num_actions=NUM_ACTIONS)
torch.set_num_threads(1)
twins = {}
for name, (t0, t1, cpu, status) in spans.items():
    inside = [b for b in builds if t0 <= b[0] <= t1]
    twins[name] = {"seconds": round(t1 - t0, 1), "python_cpu_seconds": round(cpu, 1), "cxx_builds": len(inside),
                   "cxx_build_seconds": round(sum(b[1] for b in inside), 1), "status": status}
batch = random_sampled_batch(np.random.default_rng(1), cfg.learner.batches_per_call, cfg.learner.batch_size)
for _ in range(20):
    learner.update(batch)
t = time.perf_counter()
for _ in range(100):
    learner.update(batch)
rate = 100 * cfg.learner.batches_per_call / (time.perf_counter() - t)
print(json.dumps({"twins": twins, "updates_per_second": round(rate, 1)}))
"""


def probe(cache: str, sets: list[str]) -> dict[str, Any]:
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache,
           "PYTHONPATH": os.pathsep.join(filter(None, [str(BENCH_DIR.parent), os.environ.get("PYTHONPATH")]))}
    t = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", PROBE, str(CONFIG), *sets], env=env, capture_output=True, text=True,
                         timeout=1800)
    if out.returncode:
        raise RuntimeError(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}")
    return {**json.loads(out.stdout.strip().splitlines()[-1]), "process_seconds": round(time.perf_counter() - t, 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                    help="a config override for the learner (repeatable)")
    ap.add_argument("--warm", action="store_true", help="compile a second time with the cache the first left")
    ap.add_argument("--out", type=Path, default=None, help="the JSON (default bench/results/compile-cost-<time>.json)")
    args = ap.parse_args(argv)
    from a2cper_dist import config as config_mod

    try:
        config_mod.load(str(CONFIG), args.set)
    except config_mod.ConfigError as exc:
        print(f"bench.compile_cost: {exc}", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory(prefix="compile-cost-") as cache:
        for cold in [True, False][: 2 if args.warm else 1]:
            try:
                rows.append({"cache": "empty" if cold else "the one the cold compile left", **probe(cache, args.set)})
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                print(f"bench.compile_cost: the probe failed: {exc}", file=sys.stderr)
                return 1
    print("| cache | twin | seconds | Python CPU s | C++ builds | their seconds | compiled updates/s |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        for name, t in r["twins"].items():
            print(f"| {r['cache']} | {name} | {t['seconds']} | {t['python_cpu_seconds']} | {t['cxx_builds']} | "
                  f"{t['cxx_build_seconds']} | {r['updates_per_second']} |")
    out = args.out or BENCH_DIR / "results" / f"compile-cost-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.write_text(json.dumps({"command": " ".join(["python -m bench.compile_cost", *(argv or sys.argv[1:])]),
                               "config": str(CONFIG.relative_to(BENCH_DIR.parent)), "sets": args.set, "rows": rows},
                              indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
