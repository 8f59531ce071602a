"""What waiting costs a latency-bound worker in CPU, without Ray: why env steps/s stop scaling before the cores fill.

    python -m bench.wakeups            # about 2 minutes

Two tables, each row in a fresh measurement of this process or of forked children:

1. The same work after a wait: one ``EnvWorker.step`` of 4 plain CartPole copies (the worker's forward, the
   n-step builder, the bookkeeping), timed with the thread's own CPU clock, right after a ``time.sleep`` of
   0 / 1 / 4 / 16 ms. The sleep itself is timed apart (process CPU per bare ``time.sleep``).
2. ``EnvWorker`` loops on ``LatencyCartPole-v1`` (4 ms per step, 4 sync copies) for 10 s: P processes of T
   threads, each thread one worker, no Ray; env steps/s beside P x T times one worker's, and CPU per env step.

JSON: ``bench/results/wakeups-<timestamp>.json``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import threading
import time
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
GAPS_MS = (0, 1, 4, 16)
LAYOUTS = ((1, 1), (8, 1), (2, 4), (1, 8), (16, 1), (4, 4), (2, 8))


def _worker(env_id: str, index: int) -> Any:
    from a2cper_dist import config as config_mod
    from a2cper_dist.research import latency_env  # noqa: F401  (registers LatencyCartPole-v1)
    from a2cper_dist.runtime.worker import EnvWorker

    cfg = config_mod.load(str(BENCH_DIR.parent / "configs" / "cartpole.yaml"),
                          ["worker.envs_per_worker=4", f"run.env_id={env_id}"])
    return EnvWorker(cfg, index)


def after_waits(steps: int) -> list[dict[str, Any]]:
    w = _worker("CartPole-v1", 0)
    for _ in range(50):
        w.step()
        w.take_chunks()
    rows = []
    for gap_ms in GAPS_MS:
        work, c0 = 0.0, time.process_time()
        for _ in range(steps):
            if gap_ms:
                time.sleep(gap_ms / 1000)
            t = time.thread_time()
            w.step()
            w.take_chunks()
            work += time.thread_time() - t
        total = time.process_time() - c0
        rows.append({"sleep_ms": gap_ms, "work_cpu_us_per_vector_step": round(work / steps * 1e6),
                     "all_cpu_us_per_vector_step": round(total / steps * 1e6)})
    c0 = time.process_time()
    for _ in range(steps):
        time.sleep(0.004)
    rows.append({"bare_sleep_4ms_cpu_us": round((time.process_time() - c0) / steps * 1e6)})
    w.close()
    return rows


def _loops(threads: int, seconds: float, out: Any) -> None:
    from a2cper_dist.research.latency_env import ENV_ID

    workers = [_worker(f"a2cper_dist.research.latency_env:{ENV_ID}", i) for i in range(threads)]
    for w in workers:
        w.step()
    stop = time.perf_counter() + seconds

    def loop(w: Any) -> None:
        while time.perf_counter() < stop:
            w.step()
            w.take_chunks()

    c0, s0 = time.process_time(), sum(w.env_steps for w in workers)
    ts = [threading.Thread(target=loop, args=(w,)) for w in workers]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    out.put((time.process_time() - c0, sum(w.env_steps for w in workers) - s0))


def layout(procs: int, threads: int, seconds: float) -> dict[str, Any]:
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    ps = [ctx.Process(target=_loops, args=(threads, seconds, q)) for _ in range(procs)]
    for p in ps:
        p.start()
    res = [q.get() for _ in ps]
    for p in ps:
        p.join()
    cpu, steps = sum(r[0] for r in res), sum(r[1] for r in res)
    return {"processes": procs, "threads": threads, "env_steps_per_second": round(steps / seconds),
            "cpu_us_per_env_step": round(cpu / max(steps, 1) * 1e6), "cores": round(cpu / seconds, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=400, help="vector steps per row of table 1")
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds per row of table 2")
    ap.add_argument("--out", type=Path, default=None, help="the JSON (default bench/results/wakeups-<time>.json)")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.seconds <= 0:
        print("--steps >= 1 and --seconds > 0", file=sys.stderr)
        return 2
    waits = after_waits(args.steps)
    print("| sleep before the step | the step's own CPU µs (4 copies) | all CPU µs per step |\n|---|---|---|")
    for r in waits[:-1]:
        print(f"| {r['sleep_ms']} ms | {r['work_cpu_us_per_vector_step']} | {r['all_cpu_us_per_vector_step']} |")
    print(f"a bare time.sleep(0.004): {waits[-1]['bare_sleep_4ms_cpu_us']} µs of CPU\n")
    rows = [layout(p, t, args.seconds) for p, t in LAYOUTS]
    one = next(r for r in rows if r["processes"] * r["threads"] == 1)["env_steps_per_second"]
    print("| processes x threads | env steps/s | linear | share | CPU µs per env step | cores |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        n = r["processes"] * r["threads"]
        r["linear"] = one * n
        print(f"| {r['processes']} x {r['threads']} | {r['env_steps_per_second']:,} | {one * n:,} | "
              f"{r['env_steps_per_second'] / (one * n):.0%} | {r['cpu_us_per_env_step']} | {r['cores']} |")
    out = args.out or BENCH_DIR / "results" / f"wakeups-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.write_text(json.dumps({"command": " ".join(["python -m bench.wakeups", *(argv or sys.argv[1:])]),
                               "after_waits": waits, "layouts": rows}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
