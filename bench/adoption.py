"""What one adoption of new weights costs in CPU: the weights inline in the long-poll's reply, or one put and a ref.

    python -m bench.adoption                       # 16 subscribers, 5 publications/s, both ways: ~40 s
    python -m bench.adoption --subscribers 2 --rate 36

A publisher actor (a threaded actor, as ``LearnerShell``) publishes the CartPole config's real ``Weights`` (state
dict and acting form) ``--rate`` times a second on a ``WeightsBoard``; each of ``--subscribers`` actors keeps one
``wait_newer_weights_ref`` long-poll parked there, as ``WorkerLoop`` does, and resolves each answer to the weights.
``ref``: every publication is one ``ray.put`` and the replies carry its ref (the subscriber then fetches it through
the owner); ``inline``: the replies carry the weights (``actors.weights_reply`` for weights up to
``actors.INLINE_WEIGHTS_BYTES``). Per way: the subscribers' and the publisher's CPU per adoption over
``--seconds`` (psutil), beside the subscribers' idle CPU in the same run (the actors alive, no publications).
JSON: ``bench/results/adoption-<timestamp>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

BENCH_DIR = Path(__file__).resolve().parent
NODE_IP = "127.0.0.2"


def measure(way: str, subscribers: int, rate: float, seconds: float) -> dict[str, Any]:
    """One fresh local Ray: publisher, subscribers, their CPU per adoption."""
    import psutil
    import ray

    from a2cper_dist import config as config_mod
    from a2cper_dist.nn.policy import build_actor, numpy_form, state_to_numpy
    from a2cper_dist.runtime import actors
    from a2cper_dist.runtime.embedded import RAY_INIT_OPTIONS
    from a2cper_dist.runtime.loops import WeightsBoard
    from a2cper_dist.runtime.types import Weights

    cfg = config_mod.load(str(BENCH_DIR.parent / "configs" / "cartpole.yaml"), [])
    net = build_actor(cfg.network, 4, 2)
    weights = Weights(0, 0, state_to_numpy(net), acting=numpy_form(net, 4))
    put = ray.put if way == "ref" else (lambda w: w)

    @ray.remote(num_cpus=0.01, max_concurrency=subscribers + 8)
    class Publisher:
        def __init__(self) -> None:
            self.cond, self.board, self.on = threading.Condition(), WeightsBoard(put=put), False
            threading.Thread(target=self._loop, daemon=True).start()

        def _loop(self) -> None:
            version = 0
            while True:
                time.sleep(1.0 / rate)
                if self.on:
                    version += 1
                    with self.cond:
                        self.board.publish(weights._replace(version=version))
                        self.cond.notify_all()

        def start(self) -> None:
            self.on = True

        def wait_newer_weights_ref(self, have: int) -> list[Any] | None:
            with self.cond:
                self.cond.wait_for(lambda: self.board.newer_than(have), 5.0)
                return self.board.newer_weights_ref(have)

        def pid(self) -> int:
            return os.getpid()

    @ray.remote(num_cpus=0.01)
    class Subscriber:
        def __init__(self, publisher: Any) -> None:
            self.publisher, self.adoptions = publisher, 0
            threading.Thread(target=self._loop, daemon=True).start()

        def _loop(self) -> None:
            have = 0
            while True:
                refs = ray.get(self.publisher.wait_newer_weights_ref.remote(have))
                if refs:
                    have = actors.resolve(refs[0]).version
                    self.adoptions += 1

        def count(self) -> int:
            return self.adoptions

        def pid(self) -> int:
            return os.getpid()

    ray.init(address="local", _node_ip_address=NODE_IP, num_cpus=2, log_to_driver=False, **RAY_INIT_OPTIONS)
    try:
        pub = Publisher.remote()
        subs = [Subscriber.remote(pub) for _ in range(subscribers)]
        procs = [psutil.Process(p) for p in ray.get([s.pid.remote() for s in subs])]
        pub_proc = psutil.Process(ray.get(pub.pid.remote()))

        def cpu() -> tuple[float, float]:
            return sum(sum(p.cpu_times()[:2]) for p in procs), sum(pub_proc.cpu_times()[:2])

        time.sleep(2.0)
        s0, _ = cpu()
        time.sleep(seconds / 2)
        s1, _ = cpu()
        idle = (s1 - s0) / (seconds / 2)
        ray.get(pub.start.remote())
        time.sleep(1.0)
        (s0, p0), n0 = cpu(), sum(ray.get([s.count.remote() for s in subs]))
        time.sleep(seconds)
        (s1, p1), n1 = cpu(), sum(ray.get([s.count.remote() for s in subs]))
        n = max(n1 - n0, 1)
        busy = (s1 - s0) / seconds
        return {"way": way, "subscribers": subscribers, "publications_per_second": rate,
                "weights_bytes": actors.weights_nbytes(weights), "adoptions_per_second": round(n / seconds, 1),
                "subscriber_cores": round(busy, 4), "subscriber_idle_cores": round(idle, 4),
                "subscriber_us_per_adoption": round((busy - idle) * seconds / n * 1e6),
                "publisher_us_per_adoption": round((p1 - p0) / n * 1e6)}
    finally:
        ray.shutdown()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--subscribers", type=int, default=16, help="actors that each keep one long-poll parked")
    ap.add_argument("--rate", type=float, default=5.0, help="publications per second")
    ap.add_argument("--seconds", type=float, default=10.0, help="measured seconds per way")
    ap.add_argument("--ways", default="ref,inline", help="comma-separated: ref, inline (each in a fresh Ray)")
    ap.add_argument("--out", type=Path, default=None, help="the JSON (default bench/results/adoption-<time>.json)")
    args = ap.parse_args(argv)
    ways = [w for w in args.ways.split(",") if w]
    if args.subscribers < 1 or args.rate <= 0 or args.seconds <= 0 or not set(ways) <= {"ref", "inline"}:
        print("--subscribers >= 1, --rate > 0, --seconds > 0, --ways of ref and inline", file=sys.stderr)
        return 2
    rows = []
    for way in ways:
        rows.append(measure(way, args.subscribers, args.rate, args.seconds))
        print(json.dumps(rows[-1]), flush=True)
    print("| way | adoptions/s | subscriber µs/adoption (idle taken out) | publisher µs/adoption | weights bytes |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['way']} | {r['adoptions_per_second']} | {r['subscriber_us_per_adoption']} | "
              f"{r['publisher_us_per_adoption']} | {r['weights_bytes']} |")
    out = args.out or BENCH_DIR / "results" / f"adoption-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.write_text(json.dumps({"command": " ".join(["python -m bench.adoption", *(argv or sys.argv[1:])]),
                               "rows": rows}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
