"""Chaos: CartPole on Ray while a random env worker is SIGKILLed every N seconds. Does it still solve?

    python -m bench.chaos --seeds 0,1,2 --kill-every 5
    python -m bench.chaos --seeds 0 --kill-every 0          # the same run without kills (baseline)

Each seed is one ``Driver`` run with the CartPole config (configs/cartpole.yaml: 50,000 env steps,
early stop when solved), 2 workers, ``worker.max_restarts`` high so Ray always restarts a killed
worker. From the driver's ``on_poll`` hook, every ``--kill-every`` seconds a random worker's pid is
asked for (``actor.pid.remote()``, never waited on: a restarting worker answers later or not at
all) and the process is SIGKILLed. Per seed: solved, steps and seconds to solve, kills done, and
the restarts the driver counted (summary ``worker_restarts``). Prints a table and writes JSON
(default bench/results/chaos.json).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from a2cper_dist import config as config_mod
from bench.run import BENCH_DIR, environment

CARTPOLE_CONFIG = BENCH_DIR.parent / "configs" / "cartpole.yaml"
PID_ANSWER_S = 10.0


class Killer:
    """``on_poll`` hook: every ``every`` s, SIGKILL a random worker (asked for its pid without blocking)."""

    def __init__(self, every: float, seed: int) -> None:
        self.every, self.rng = every, random.Random(seed)
        self.kills: list[dict[str, Any]] = []
        self.skipped: list[str] = []
        self.t0: float | None = None
        self.next_at = 0.0
        self.pending: tuple[int, Any, float] | None = None  # (worker index, pid ref, asked at)

    def __call__(self, backend: Any, snap: Any) -> None:
        now = time.monotonic()
        if self.t0 is None:
            self.t0, self.next_at = now, now + self.every
        if self.pending is not None:
            self._finish(backend, snap, now)
        elif self.every > 0 and now >= self.next_at:
            self.next_at = now + self.every
            index = self.rng.randrange(len(backend.workers))
            self.pending = (index, backend.workers[index].pid.remote(), now)

    def _finish(self, backend: Any, snap: Any, now: float) -> None:
        ray = backend.ray
        index, ref, asked = self.pending
        if not ray.wait([ref], timeout=0)[0]:
            if now - asked > PID_ANSWER_S:
                self.skipped.append(f"worker {index}: no pid within {PID_ANSWER_S:.0f} s")
                self.pending = None
            return
        self.pending = None
        try:
            pid = ray.get(ref)
        except ray.exceptions.RayActorError as exc:
            self.skipped.append(f"worker {index}: {type(exc).__name__}")
            return
        if any(k["pid"] == pid for k in self.kills):
            self.skipped.append(f"worker {index}: pid {pid} already killed")
            return
        os.kill(pid, signal.SIGKILL)
        self.kills.append({"t": round(now - self.t0, 1), "worker": index, "pid": pid,
                           "env_steps": sum(s.env_steps for s in snap.workers), "restarts_seen": list(snap.restarts)})


def run_seed(seed: int, every: float, overrides: list[str], echo) -> dict[str, Any]:
    from a2cper_dist.runtime.driver import Driver
    from a2cper_dist.runtime.envs import check_env

    cfg = config_mod.load(CARTPOLE_CONFIG, [f"run.seed={seed}", "worker.num_workers=2", "worker.max_restarts=1000",
                                            "worker.unhealthy_after_s=20", *overrides])
    killer = Killer(every, seed)
    lines: list[str] = []

    def log(line: str) -> None:
        lines.append(line)
        echo(f"seed {seed}: {line}")

    with tempfile.TemporaryDirectory(prefix="a2cper-chaos-") as tmp:
        t = time.time()
        try:
            summary = Driver(cfg, check_env(cfg.run.env_id, cfg.env), Path(tmp) / "run", echo=log, on_poll=killer).run()
            error = None
        except Exception as exc:  # a run that fails is a result too
            summary, error = (json.loads((Path(tmp) / "run" / "summary.json").read_text()),
                              f"{type(exc).__name__}: {exc}")
        wall = time.time() - t
    keys = ("status", "solved", "solved_at_env_steps", "solved_at_seconds", "env_steps", "updates", "wall_seconds",
            "eval_return_mean", "worker_restarts", "workers_alive", "env_steps_per_second", "updates_per_second")
    return {"seed": seed, "kill_every_s": every, "error": error, "kills": len(killer.kills),
            "restarts": summary.get("worker_restarts"), "kill_log": killer.kills, "skipped_kills": killer.skipped,
            "summary": {k: summary.get(k) for k in keys}, "bench_wall_seconds": round(wall, 1),
            "health_lines": [x for x in lines if "workers:" in x]}


def table(rows: list[dict[str, Any]]) -> str:
    head = ["seed", "solved", "steps to solve", "s to solve", "env steps", "kills", "restarts", "skipped", "status"]
    body = [[str(r["seed"]), str(r["summary"]["solved"]), str(r["summary"]["solved_at_env_steps"]),
             str(r["summary"]["solved_at_seconds"]), f"{r['summary']['env_steps']:,}", str(r["kills"]),
             str(r["restarts"]), str(len(r["skipped_kills"])), str(r["summary"]["status"])] for r in rows]
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(head), "  ".join("-" * w for w in widths), *(line(b) for b in body)])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.chaos", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds (default 0,1,2)")
    p.add_argument("--kill-every", type=float, default=5.0, help="seconds between kills; 0: no kills (default 5)")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="config override section.field=value")
    p.add_argument("--out", default=str(BENCH_DIR / "results" / "chaos.json"), help="JSON path")
    args = p.parse_args(argv)

    def echo(line: str) -> None:
        print(f"  {line}", file=sys.stderr, flush=True)

    rows = [run_seed(int(s), args.kill_every, args.overrides, echo) for s in args.seeds.split(",")]
    doc = {"command": " ".join(sys.argv), "kill_every_s": args.kill_every, "config_file": str(CARTPOLE_CONFIG),
           "overrides": args.overrides, "environment": environment("cpu"), "runs": rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    kills, restarts = sum(r["kills"] for r in rows), sum(r["restarts"] or 0 for r in rows)
    print(f"\nchaos: CartPole-v1, 2 workers, a random worker SIGKILLed every {args.kill_every:g} s\n")
    print(table(rows))
    print(f"\n{sum(bool(r['summary']['solved']) for r in rows)}/{len(rows)} solved; {kills} kills, {restarts} restarts "
          f"counted by the driver (each kill: time, worker, pid in the JSON's kill_log)")
    print(f"JSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
