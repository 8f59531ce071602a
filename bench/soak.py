"""Soak: a long CartPole Ray run with a deliberately slow learner; is memory flat once the replay is full?

    python -m bench.soak                 # 20 minutes
    python -m bench.soak --minutes 1     # smoke check (the buffer may not fill: no verdict then)

The learner is slowed by configuration only (a wider network, a larger batch; the factor is
measured as standalone updates/s against the default config). Every ``--sample-every`` seconds,
from the driver's ``on_poll`` hook: the RSS of every process of the run (driver, replay, learner,
each worker, and the Ray processes below the driver), the object store's use, and the run's counters.
Prints a table and writes the whole time series as JSON (default bench/results/soak.json).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from bench.run import BENCH_DIR, Timing, cfg_with, environment, learner_rate

SLOW = ("network.d_model=128", "network.hidden=256", "learner.batch_size=1024")
TOLERANCE_MB, TOLERANCE_FRACTION = 50.0, 0.10
MB = 1024 * 1024


class SoakDone(Exception):
    """Raised from the poll hook when the time is up; the driver then stops the backend and Ray."""


def soak_config(capacity: int, min_size: int, overrides: list[str] = ()) -> Any:
    return cfg_with("run.env_id=CartPole-v1", "worker.num_workers=2", "run.total_env_steps=1000000000",
                    "run.early_stop=false", "checkpoint.every_seconds=0", "eval.episodes=2",
                    "eval.every_env_steps=5000", f"replay.capacity={capacity}", f"replay.min_size={min_size}", *SLOW,
                    *overrides)


def slowdown(cfg: Any) -> dict[str, float]:
    """Standalone learner updates/s of the default config and of the soak's (slowed, plus any --set)."""
    timing = Timing(2.0, 1, 2)
    default, _ = learner_rate(cfg_with(), timing)
    slow, _ = learner_rate(cfg, timing)
    return {"default_updates_per_second": default, "slow_updates_per_second": slow, "factor": default / slow}


def object_store() -> dict[str, int] | None:
    """The object store's use on this node, from the raylet (what ``ray memory --stats-only`` prints)."""
    import ray
    from ray._private import internal_api

    try:
        state = internal_api.get_state_from_address(ray.get_runtime_context().gcs_address)
        s = internal_api.get_memory_info_reply(state, timeout_seconds=10).store_stats
    except Exception:  # a private API: a sample without it is still a sample
        return None
    return {"used_bytes": int(s.object_store_bytes_used), "primary_copy_bytes": int(s.object_store_bytes_primary_copy),
            "fallback_bytes": int(s.object_store_bytes_fallback), "capacity_bytes": int(s.object_store_bytes_avail),
            "num_local_objects": int(s.num_local_objects), "spilled_bytes_total": int(s.spilled_bytes_total)}


def process_label(proc: psutil.Process, roles: dict[int, str]) -> str:
    if proc.pid in roles:
        return roles[proc.pid]
    try:
        cmd = proc.cmdline()
    except psutil.Error:
        return f"? ({proc.pid})"
    exe = os.path.basename(cmd[0]) if cmd else proc.name()
    if exe.startswith("ray::"):
        return f"{exe} ({proc.pid})"  # an idle or other Ray worker process
    script = next((os.path.basename(c) for c in cmd[1:] if c.endswith(".py")), None)
    return f"{script or exe} ({proc.pid})"


def memory_by_process(roles: dict[int, str]) -> dict[str, dict[str, float]]:
    """RSS, USS and shared MB of the driver and everything below it (embedded Ray: gcs, raylet, agents, workers).

    RSS counts the object-store pages a process has touched (shared memory); USS is its private memory only.
    """
    me = psutil.Process()
    out = {}
    for proc in [me, *me.children(recursive=True)]:
        try:
            m = proc.memory_full_info()
        except psutil.Error:
            continue
        out[process_label(proc, roles)] = {"rss": m.rss / MB, "uss": m.uss / MB, "shared": m.shared / MB}
    return out


def memory_columns(mem: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    return {f"{kind}_mb": {name: m[kind] for name, m in mem.items()} for kind in ("rss", "uss", "shared")}


def learner_heap(shell: Any) -> dict[str, int] | None:
    """Runs inside the learner actor (``__ray_call__``): its malloc heap, to tell a leak from fragmentation."""
    from a2cper_dist.telemetry import heap

    return heap.stats()


class Sampler:
    """The driver's ``on_poll`` hook: a sample every ``every`` seconds, ``SoakDone`` after ``seconds``."""

    def __init__(self, seconds: float, every: float, echo) -> None:
        self.seconds, self.every, self.echo = seconds, every, echo
        self.samples: list[dict[str, Any]] = []
        self.roles: dict[int, str] = {os.getpid(): "driver"}
        self.t0: float | None = None
        self.next_at = 0.0
        self.restarts_seen = 0

    def actor_roles(self, backend: Any) -> None:
        ray = backend.ray
        from a2cper_dist.runtime.backends import replay_labels

        actors = {**dict(zip(replay_labels(len(backend.replays)), backend.replays)), "learner": backend.learner,
                  **{f"worker {i}": w for i, w in enumerate(backend.workers)}}
        for name, actor in actors.items():
            try:
                self.roles[ray.get(actor.pid.remote(), timeout=30)] = name
            except Exception as exc:  # a restarting worker: labelled by its command line instead
                self.echo(f"no pid for {name}: {type(exc).__name__}")

    def __call__(self, backend: Any, snap: Any) -> None:
        now = time.monotonic()
        if self.t0 is None:
            self.t0 = now
            self.actor_roles(backend)
        if sum(snap.restarts) != self.restarts_seen:
            self.restarts_seen = sum(snap.restarts)
            self.actor_roles(backend)  # a restarted worker has a new pid
        if now >= self.next_at:
            self.next_at = now + self.every
            self.sample(now - self.t0, backend, snap)
        if now - self.t0 >= self.seconds:
            raise SoakDone

    @staticmethod
    def heap_mb(backend: Any) -> dict[str, float] | None:
        try:
            raw = backend.ray.get(backend.learner.__ray_call__.remote(learner_heap), timeout=30)
        except Exception:  # a private hook on a busy actor: a sample without it is still a sample
            return None
        return None if raw is None else {k: round(v / MB, 1) for k, v in raw.items()}

    def sample(self, t: float, backend: Any, snap: Any) -> None:
        rp, lr = snap.replay, snap.learner
        row = {"t": round(t, 1), "env_steps": sum(s.env_steps for s in snap.workers), "updates": lr["updates"],
               "replay_size": rp["size"], "replay_capacity": rp["capacity"], "insert_waits": rp["insert_waits"],
               "sample_waits": rp["sample_waits"], "restarts": sum(snap.restarts),
               **memory_columns(memory_by_process(self.roles)), "object_store": object_store(),
               "learner_heap_mb": self.heap_mb(backend)}
        self.samples.append(row)
        total = sum(row["rss_mb"].values())  # shared pages count in every process that touched them
        store = row["object_store"]["used_bytes"] / MB if row["object_store"] else float("nan")
        h = row["learner_heap_mb"]
        heap = f"  learner heap in use {h['in_use']:,.0f} MB, free {h['free']:,.0f} MB" if h else ""
        self.echo(f"[{t:6.0f}s] env_steps {row['env_steps']:,}  updates {row['updates']:,}  replay "
                  f"{row['replay_size']:,}/{row['replay_capacity']:,}  RSS total {total:,.0f} MB  store {store:.1f} MB"
                  + heap)


def growth_rows(samples: list[dict[str, Any]], full: int | None, key: str) -> list[dict[str, Any]]:
    """Per process, for ``key`` (rss_mb or uss_mb): peak, value when the buffer first was full, at the end."""
    names = sorted({n for s in samples for n in s[key]}, key=lambda n: (n[0].isdigit() or "(" in n, n))
    rows = []
    for name in names:
        series = [(s["t"], s[key][name]) for s in samples if name in s[key]]
        row = {"process": name, "peak_mb": max(v for _, v in series), "first_t": series[0][0], "last_t": series[-1][0],
               "at_full_mb": None, "end_mb": series[-1][1], "growth_mb": None, "growth_pct": None, "flat": None}
        at_full = samples[full][key].get(name) if full is not None else None
        if at_full is not None and samples[-1][key].get(name) is not None and full < len(samples) - 1:
            growth = row["end_mb"] - at_full
            after = [(t, v) for t, v in series if t >= samples[full]["t"]]
            slope = np.polyfit([t for t, _ in after], [v for _, v in after], 1)[0] * 3600 if len(after) > 2 else None
            row.update(at_full_mb=at_full, growth_mb=growth, growth_pct=100 * growth / at_full,
                       flat=growth <= max(TOLERANCE_MB, TOLERANCE_FRACTION * at_full), slope_mb_per_hour=slope)
        rows.append(row)
    return rows


def verdict(rows: list[dict[str, Any]]) -> str | None:
    judged = [r for r in rows if r["flat"] is not None]
    return None if not judged else ("flat" if all(r["flat"] for r in judged) else "growing")


def heap_summary(samples: list[dict[str, Any]], full: int | None) -> dict[str, Any] | None:
    """The learner's malloc heap (MB) when the buffer first was full, at the end, and its peaks."""
    heaps = [s.get("learner_heap_mb") for s in samples]
    seen = [h for h in heaps if h]
    if not seen:
        return None
    at_full = next((h for h in heaps[full:] if h), None) if full is not None else None
    return {"at_full": at_full, "end": seen[-1], "peak_in_use": max(h["in_use"] for h in seen),
            "peak_free": max(h["free"] for h in seen), "peak_arena": max(h["arena"] for h in seen)}


def analyse(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """RSS and USS per process (peak, at buffer full, at the end), a verdict for each, the object store's peak."""
    full = next((i for i, s in enumerate(samples) if s["replay_size"] >= s["replay_capacity"]), None)
    rss, uss = growth_rows(samples, full, "rss_mb"), growth_rows(samples, full, "uss_mb")
    stores = [s["object_store"] for s in samples if s["object_store"]]
    return {"buffer_full_at_s": samples[full]["t"] if full is not None else None, "processes": rss,
            "processes_uss": uss, "verdict": verdict(rss), "verdict_uss": verdict(uss),
            "object_store_peak_bytes": max((s["used_bytes"] for s in stores), default=None),
            "object_store_end_bytes": stores[-1]["used_bytes"] if stores else None,
            "learner_heap_mb": heap_summary(samples, full),
            "not_judged": [r["process"] for r in rss if r["flat"] is None]}


def fmt_mb(v: float | None) -> str:
    return "-" if v is None else f"{v:,.1f}"


def flat_cell(flat: bool | None) -> str:
    return "-" if flat is None else ("yes" if flat else "NO")


def table(result: dict[str, Any]) -> str:
    head = ["process", "RSS peak", "RSS at full", "RSS end", "growth MB", "growth %", "MB/h fit", "flat", "USS at full",
            "USS end", "USS growth", "MB/h fit", "flat"]
    uss = {r["process"]: r for r in result["processes_uss"]}
    body = [[r["process"], fmt_mb(r["peak_mb"]), fmt_mb(r["at_full_mb"]), fmt_mb(r["end_mb"]), fmt_mb(r["growth_mb"]),
             fmt_mb(r["growth_pct"]), fmt_mb(r.get("slope_mb_per_hour")), flat_cell(r["flat"]),
             fmt_mb(uss[r["process"]]["at_full_mb"]), fmt_mb(uss[r["process"]]["end_mb"]),
             fmt_mb(uss[r["process"]]["growth_mb"]), fmt_mb(uss[r["process"]].get("slope_mb_per_hour")),
             flat_cell(uss[r["process"]]["flat"])]
            for r in result["processes"]]
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    line = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w)  # noqa: E731
                                   for i, (c, w) in enumerate(zip(cells, widths)))
    return "\n".join([line(head), "  ".join("-" * w for w in widths), *(line(b) for b in body)])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=20.0, help="length of the run (default 20)")
    p.add_argument("--sample-every", type=float, default=10.0, help="seconds between samples (default 10)")
    p.add_argument("--capacity", type=int, default=4000, help="replay capacity (default 4000: full in a few minutes)")
    p.add_argument("--min-size", type=int, default=2000, help="replay.min_size (default 2000)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="a config override on top of the soak's config (repeatable)")
    p.add_argument("--out", default=str(BENCH_DIR / "results" / "soak.json"), help="JSON path")
    args = p.parse_args(argv)

    from a2cper_dist.config import ConfigError
    from a2cper_dist.runtime.driver import Driver
    from a2cper_dist.runtime.envs import check_env

    try:
        cfg = soak_config(args.capacity, args.min_size, args.overrides)
    except ConfigError as exc:
        p.error(str(exc))

    def echo(line: str) -> None:
        print(f"  {line}", file=sys.stderr, flush=True)

    echo("standalone learner rates (default vs slowed config) ...")
    slow = slowdown(cfg)
    echo(f"learner slowed {slow['factor']:.1f}x: {slow['default_updates_per_second']:.1f} -> "
         f"{slow['slow_updates_per_second']:.1f} updates/s standalone")
    sampler = Sampler(args.minutes * 60, args.sample_every, echo)
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="a2cper-soak-") as tmp:
        try:
            Driver(cfg, check_env(cfg.run.env_id, cfg.env), Path(tmp) / "soak", echo=echo, on_poll=sampler).run()
            ended = "the run ended by itself (budget spent?)"
        except SoakDone:
            ended = "stopped after the given minutes"
    result = analyse(sampler.samples)
    doc = {"command": " ".join(sys.argv), "minutes": args.minutes, "ended": ended,
           "wall_seconds": round(time.time() - t0, 1), "slowdown": slow, "slow_overrides": list(SLOW),
           "overrides": args.overrides,
           "tolerance": {"mb": TOLERANCE_MB, "fraction": TOLERANCE_FRACTION,
                         "rule": "flat if M(end) - M(buffer full) <= max(50 MB, 10% of M(buffer full)), "
                                 "M = RSS, and again M = USS"},
           "environment": environment("cpu"), "config": cfg.to_dict(), "result": result, "samples": sampler.samples}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"\nsoak: {args.minutes:g} min, {ended}; learner slowed {slow['factor']:.1f}x "
          f"({slow['default_updates_per_second']:.0f} -> {slow['slow_updates_per_second']:.0f} updates/s standalone)")
    print(f"replay full (capacity {args.capacity:,}) at {result['buffer_full_at_s']} s; object store peak "
          f"{fmt_mb(result['object_store_peak_bytes'] / MB if result['object_store_peak_bytes'] is not None else None)}"
          f" MB, at the end "
          f"{fmt_mb(result['object_store_end_bytes'] / MB if result['object_store_end_bytes'] is not None else None)}"
          f" MB\n")
    print(table(result))
    h = result["learner_heap_mb"]
    if h and h["at_full"]:
        print(f"\nlearner malloc heap (MB; in use / free but kept / arena): at buffer full "
              f"{h['at_full']['in_use']:,.0f} / "
              f"{h['at_full']['free']:,.0f} / {h['at_full']['arena']:,.0f}, at the end {h['end']['in_use']:,.0f} / "
              f"{h['end']['free']:,.0f} / {h['end']['arena']:,.0f}; peak free {h['peak_free']:,.0f}")
    none = "none (the buffer was not full before the last sample)"
    print(f"\nverdict, RSS: {result['verdict'] or none}; private memory (USS): {result['verdict_uss'] or none} "
          f"(flat = growth after buffer full <= max({TOLERANCE_MB:.0f} MB, {TOLERANCE_FRACTION:.0%}) per process; "
          "MB; MB/h fit: slope of a line through the samples after buffer full; "
          "RSS includes the object-store pages a process touched)")
    print(f"JSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
