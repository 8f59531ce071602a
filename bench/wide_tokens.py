"""The learner's updates/s on 64 features by token count, against 4 features, eager or compiled, in turn.

    python -m bench.wide_tokens                      # eager and compiled (blocking), JSON to bench/results/
    python -m bench.wide_tokens --modes eager --out /tmp/wide.json

``bench.run``'s ``wide`` rows take the default learner (eager, ``network.max_tokens`` 8) at several widths;
this one holds the width at 64 (``DistractorCartPole-v1``'s) and varies what the attention makes of it: 4, 8,
16 and 64 tokens (groups of 16, 8, 4 and 1 neighbouring features), with the mlp encoder and both encoders at 4
features beside them. Every learner is built first (compiled ones compile then, before any timing); then
their timed windows run in turn (``bench.run.interleaved_rates``: a busy machine slows all alike). One torch
thread; random batches of the default size. Prints each rate and its ratio to the attention at 4 features
in the same mode.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from bench import run as br

CASES = ((4, "attention", 8), (64, "attention", 4), (64, "attention", 8), (64, "attention", 16),
         (64, "attention", 64), (4, "mlp", 8), (64, "mlp", 8))
"""(features, encoder, network.max_tokens); the first is every ratio's reference."""


def learner_at(features: int, encoder: str, max_tokens: int, mode: str) -> tuple:
    """``bench.run.wide_learner`` with ``network.max_tokens`` and ``learner.compile=mode``."""
    return br.wide_learner(features, encoder, f"network.max_tokens={max_tokens}", f"learner.compile={mode}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.wide_tokens", description=__doc__.splitlines()[0])
    p.add_argument("--modes", default="eager,blocking",
                   help="comma-separated learner.compile modes (default eager,blocking: compiled before timing)")
    p.add_argument("--seconds", type=float, default=2.0, help="length of each timed window (default 2)")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/wide-tokens-<timestamp>.json)")
    args = p.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    if not modes or set(modes) - {"eager", "blocking"}:
        p.error(f"--modes takes eager and/or blocking, got {args.modes!r}")
    torch.set_num_threads(1)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else br.BENCH_DIR / "results" / f"wide-tokens-{stamp}.json"
    doc: dict = {"argv": sys.argv[1:], "torch": torch.__version__, "cases": [list(c) for c in CASES], "modes": {}}
    for mode in modes:
        t0 = time.perf_counter()
        learners = {case: learner_at(*case, mode) for case in CASES}
        built = time.perf_counter() - t0
        rates = br.interleaved_rates(learners, br.Timing(args.seconds, 3, 20))
        base = rates[CASES[0]]
        rows = [{"features": f, "encoder": e, "max_tokens": t, "updates_per_second": round(rates[(f, e, t)], 1),
                 "ms_per_update": round(1000.0 / rates[(f, e, t)], 3),
                 "ratio_to_4_features_attention": round(rates[(f, e, t)] / base, 3)} for f, e, t in CASES]
        doc["modes"][mode] = {"build_seconds": round(built, 1), "rows": rows}
        print(f"{mode} (built in {built:.1f} s)")
        for r in rows:
            print(f"  F={r['features']:3d} {r['encoder']:9s} max_tokens {r['max_tokens']:2d}  "
                  f"{r['updates_per_second']:8.1f} updates/s  {r['ms_per_update']:7.3f} ms  "
                  f"{r['ratio_to_4_features_attention']:.2f}x F=4 attention")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"JSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
