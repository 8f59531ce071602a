"""Each data-path component's ceiling, alone and over Ray: where a larger cluster would hit a wall first.

    python -m bench.ceilings                # about 3 minutes: table + bench/results/ceilings-<timestamp>.json
    python -m bench.ceilings --quick        # tiny sizes, for smoke testing only

Rows (each beside its reference from the same run):
- replay alone at 1M capacity (in-process): inserts/s in the workers' chunks, prioritized sample + priority
  update calls/s, beside the 100k-capacity figures (how the sum-tree's depth costs);
- the replay actor over Ray: inserts/s pushed from the driver with a window of calls in flight (as a worker
  pushes), and sample + update round trips/s, beside the same calls in-process;
- the driver's poll: the seconds and driver CPU of one ``stats`` round over N trivial actors (N = 1 .. 32), per
  actor, beside one round trip to one actor.
docs/scaling.md turns these into the cluster size at which each component becomes the limit.
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.run import (
    ADD_CHUNK,
    BENCH_DIR,
    NUM_ACTIONS,
    OBS_DIM,
    REPLAY_BATCH,
    Report,
    Timing,
    cfg_with,
    environment,
    random_transitions,
    table,
)

NODE_IP = "127.0.0.2"
BIG, SMALL = 1_000_000, 100_000
POLL_SIZES = (1, 2, 4, 8, 16, 32)
PUSH_WINDOW = 4


def filled_replay(capacity: int, chunks: Any) -> Any:
    from a2cper_dist.replay import PrioritizedReplay

    cfg = cfg_with(f"replay.capacity={capacity}", f"learner.batch_size={REPLAY_BATCH}")
    replay = PrioritizedReplay(cfg.replay, OBS_DIM, NUM_ACTIONS, REPLAY_BATCH, cfg.learner.replay_ratio,
                               10 * capacity, seed=0)
    while replay.inserted < capacity:
        replay.add(next(chunks))
    return replay


def bench_replay_alone(report: Report, timing: Timing, big: int, small: int) -> dict[str, float]:
    rng = np.random.default_rng(0)
    chunks = itertools.cycle([random_transitions(rng, ADD_CHUNK) for _ in range(16)])
    prios = rng.uniform(0.01, 2.0, (1, REPLAY_BATCH))
    rates: dict[str, float] = {}
    for capacity in (small, big):
        replay = filled_replay(capacity, chunks)
        rates[f"add_{capacity}"] = timing.rate(lambda r=replay: r.add(next(chunks)), ADD_CHUNK)

        def sample_update(r: Any = replay) -> None:
            s = r.sample(1)
            r.update_priorities(s.indices, s.generations, prios)

        rates[f"sample_{capacity}"] = timing.rate(sample_update)
        del replay
    report.add("replay alone", f"PER add, chunks of {ADD_CHUNK}, capacity {big:,} filled", rates[f"add_{big}"],
               "transitions/s", rates[f"add_{small}"], f"the same at capacity {small:,}")
    report.add("replay alone", f"PER sample+update B={REPLAY_BATCH}, capacity {big:,}", rates[f"sample_{big}"],
               "calls/s", rates[f"sample_{small}"], f"the same at capacity {small:,}")
    return rates


def bench_replay_actor(report: Report, timing: Timing, capacity: int, alone: dict[str, float]) -> dict[str, float]:
    """The replay's Ray shell: pushes with a window in flight, and sample + priority round trips."""
    import ray

    from a2cper_dist.runtime.actors import remote_classes

    # A tolerance this large switches the rate limiter off: neither side ever waits, so the rows are the calls' cost.
    cfg = cfg_with(f"replay.capacity={capacity}", f"learner.batch_size={REPLAY_BATCH}", "replay.rate_tolerance=1e12")
    replay_cls, _, _ = remote_classes(cfg)
    replay = replay_cls.remote(cfg, OBS_DIM, NUM_ACTIONS)
    rng = np.random.default_rng(1)
    chunk_refs = [ray.put(random_transitions(rng, ADD_CHUNK)) for _ in range(16)]
    cycle = itertools.cycle(chunk_refs)
    ray.get([replay.add.remote(next(cycle)) for _ in range(40)])
    in_flight: list[Any] = []

    def push() -> None:
        in_flight.append(replay.add.remote(next(cycle)))
        if len(in_flight) >= PUSH_WINDOW:
            ray.get(in_flight.pop(0))

    add_rate = timing.rate(push, ADD_CHUNK)
    ray.get(in_flight)
    prios = rng.uniform(0.01, 2.0, (1, REPLAY_BATCH))

    def sample_update() -> None:
        s = ray.get(replay.sample.remote(1))
        ray.get(replay.update_priorities.remote(s.indices, s.generations, prios))

    sample_rate = timing.rate(sample_update)
    ray.kill(replay)
    small = min(k for k in alone if k.startswith("add_"))
    report.add("replay actor (Ray)", f"PER add over Ray, {PUSH_WINDOW} calls in flight, chunks of {ADD_CHUNK}",
               add_rate, "transitions/s", alone[small], "the same adds in-process")
    report.add("replay actor (Ray)", f"PER sample+update round trips over Ray, B={REPLAY_BATCH}", sample_rate,
               "calls/s", alone[small.replace("add", "sample")], "the same calls in-process")
    return {"add": add_rate, "sample": sample_rate}


class _Stats:
    """A stand-in for a worker: answers ``stats`` with a dict of the size the driver polls."""

    def stats(self) -> dict[str, Any]:
        return {"env_steps": 123456, "episodes": 789, "returns": [100.0] * 8, "lengths": [100] * 8,
                "weights_version": 42, "updates_seen": 420, "error": None}


def bench_poll(report: Report, sizes: tuple[int, ...], rounds: int) -> dict[int, dict[str, float]]:
    import ray

    cls = ray.remote(num_cpus=0)(_Stats)
    actors = [cls.remote() for _ in range(max(sizes))]
    ray.get([a.stats.remote() for a in actors])
    out: dict[int, dict[str, float]] = {}
    for n in sizes:
        walls, cpus = [], []
        for _ in range(rounds):
            w0, c0 = time.perf_counter(), time.process_time()
            ray.get([a.stats.remote() for a in actors[:n]])
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        out[n] = {"wall_s": statistics.median(walls), "driver_cpu_s": statistics.median(cpus)}
    one = out[sizes[0]]["wall_s"]
    for n in sizes:
        r = out[n]
        report.add("driver poll", f"one stats round over {n} actors, per actor", r["wall_s"] / n * 1e3, "ms",
                   one * 1e3, "one round trip to one actor",
                   note=f"round {r['wall_s'] * 1e3:.2f} ms, driver CPU {r['driver_cpu_s'] / n * 1e3:.3f} ms/actor")
    for a in actors:
        ray.kill(a)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.ceilings", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes for smoke testing (numbers not meaningful)")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/ceilings-<timestamp>.json)")
    args = p.parse_args(argv)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"ceilings-{stamp}.json"
    timing = Timing(0.15, 1, 2) if args.quick else Timing(1.5, 3, 5)
    big, small = (20_000, 2_000) if args.quick else (BIG, SMALL)
    import ray

    report = Report()
    print("  replay alone ...", file=sys.stderr, flush=True)
    alone = bench_replay_alone(report, timing, big, small)
    ray.init(address="local", _node_ip_address=NODE_IP, num_cpus=2, include_dashboard=False,
             logging_level="error", log_to_driver=False)
    try:
        print("  replay actor ...", file=sys.stderr, flush=True)
        actor = bench_replay_actor(report, timing, small, alone)
        print("  driver poll ...", file=sys.stderr, flush=True)
        poll = bench_poll(report, POLL_SIZES[:3] if args.quick else POLL_SIZES, 5 if args.quick else 50)
    finally:
        ray.shutdown()
    print(table(report.rows))
    result = {"rows": report.rows, "replay_alone": alone, "replay_actor": actor,
              "poll": {str(k): v for k, v in poll.items()}, "environment": environment("cpu"),
              "quick": args.quick, "command": " ".join(["python -m bench.ceilings", *sys.argv[1:]])}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"json: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
