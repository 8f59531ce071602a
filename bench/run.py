"""Benchmarks of a2cper_dist, each figure printed next to its limit measured in the same run.

    python -m bench.run                 # full run (about a minute of micro-benchmarks + a 15k-step system run)
    python -m bench.run --quick         # tiny sizes, for smoke testing only
    python -m bench.run --skip-system   # micro-benchmarks only
    python bench/run.py --out my.json   # also works; JSON goes to bench/results/ by default

Sections: replay (in-process), learner (standalone update), update (one update against one
SB3 DQN gradient step, eager and compiled, and the compile seconds: ``bench/update.py``),
worker (env steps vs a bare vector env), system (the real Ray training through ``Driver``).
See bench/README.md.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from a2cper_dist import config as config_mod
from a2cper_dist.config import Config
from a2cper_dist.runtime.types import SampledBatch, TransitionBatch

BENCH_DIR = Path(__file__).resolve().parent
OBS_DIM, NUM_ACTIONS = 4, 2  # CartPole
REPLAY_CAPACITY = 100_000
REPLAY_BATCH = 256
ADD_CHUNK = 64
LEARNER_BATCHES = (128, 256)
ENCODERS = ("attention", "mlp")
WORKER_WIDTHS = (4, 16)
WIDE_FEATURES = (4, 16, 64, 256)
ENV_ID = "CartPole-v1"


class Timing:
    """How long each measurement runs: ``windows`` timed windows of ``seconds`` after ``warmup`` calls."""

    def __init__(self, seconds: float, windows: int, warmup: int) -> None:
        self.seconds, self.windows, self.warmup = seconds, windows, warmup

    def rate(self, fn: Callable[[], Any], work_per_call: float = 1.0) -> float:
        """Median over the windows of ``work_per_call * calls / elapsed``."""
        for _ in range(self.warmup):
            fn()
        rates = []
        for _ in range(self.windows):
            calls = 0
            t0 = time.perf_counter()
            while True:
                fn()
                calls += 1
                elapsed = time.perf_counter() - t0
                if elapsed >= self.seconds:
                    break
            rates.append(work_per_call * calls / elapsed)
        return statistics.median(rates)


class Report:
    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def add(self, section: str, name: str, value: float | None, unit: str, reference: float | None = None,
            reference_is: str = "", note: str = "", ratio: float | None = None) -> dict[str, Any]:
        if ratio is None and value is not None and reference:
            ratio = value / reference
        row = {"section": section, "name": name, "value": value, "unit": unit, "reference": reference,
               "reference_is": reference_is, "ratio": ratio, "note": note}
        self.rows.append(row)
        return row


def bench_metrics(report: Report, timing: Timing) -> None:
    """What the Prometheus endpoint costs the driver: one metrics update per poll, and one scrape."""
    import urllib.request

    from a2cper_dist.runtime.backends import RunStatus
    from a2cper_dist.runtime.driver import Driver
    from a2cper_dist.runtime.envs import check_env
    from a2cper_dist.runtime.types import EpisodeStats
    from a2cper_dist.telemetry.histogram import UPDATE_SECONDS_BUCKETS, Histogram
    from a2cper_dist.telemetry.metrics import MetricsServer

    with tempfile.TemporaryDirectory() as tmp:
        driver = Driver(cfg_with(), check_env(ENV_ID), tmp, echo=lambda line: None)
        learner = {"updates": 5000, "weights_version": 500, "busy_seconds": 20.0, "wall_seconds": 21.0,
                   "update_seconds": Histogram(UPDATE_SECONDS_BUCKETS).to_dict(), "actor_loss": 0.1,
                   "critic_loss": 0.2, "entropy": 0.3, "importance_weight_mean": 0.4}
        replay = {"size": 10_000, "capacity": 100_000, "inserted": 10_000, "sampled": 640_000, "priority_sum": 1e4,
                  "priority_max": 3.0, "insert_waits": 10, "sample_waits": 3}
        workers = [EpisodeStats(5000, 50, [100.0, 120.0], [100, 120], 499, 4990) for _ in range(2)]
        snap = RunStatus(workers, learner, replay, [], 2, [0, 0], [], [])
        per_poll = 1.0 / timing.rate(lambda: driver._update_metrics(snap, 10_000))
        server = MetricsServer(driver.metrics, "127.0.0.1", 0)
        url = f"http://127.0.0.1:{server.port}/metrics"
        try:
            per_scrape = 1.0 / timing.rate(lambda: urllib.request.urlopen(url, timeout=5).read())
        finally:
            server.close()
    polls_per_second = 4  # the driver polls its actors every 0.25 s
    report.add("metrics", "driver metrics update, per poll", per_poll * 1e6, "us",
               note=f"{polls_per_second} polls/s: {per_poll * polls_per_second * 100:.3f}% of one core")
    report.add("metrics", "one scrape of /metrics (serve + HTTP)", per_scrape * 1e3, "ms",
               note=f"at a 5 s scrape interval: {per_scrape / 5 * 100:.3f}% of one core")


def cfg_with(*overrides: str) -> Config:
    return config_mod.load(None, list(overrides))


# ----------------------------------------------------------------------------- 1. replay

def random_transitions(rng: np.random.Generator, n: int) -> TransitionBatch:
    return TransitionBatch(
        obs=rng.standard_normal((n, OBS_DIM), dtype=np.float32),
        action=rng.integers(0, NUM_ACTIONS, n).astype(np.int64),
        reward=rng.random(n, dtype=np.float32),
        next_obs=rng.standard_normal((n, OBS_DIM), dtype=np.float32),
        discount=np.full(n, 0.99 ** 3, np.float32),
        terminated=(rng.random(n) < 0.05).astype(np.float32),
        behaviour_probs=rng.uniform(0.2, 0.8, (n, NUM_ACTIONS)).astype(np.float32),
    )


def bench_replay(report: Report, timing: Timing) -> None:
    from a2cper_dist.replay import PrioritizedReplay, SumTree

    rng = np.random.default_rng(0)
    chunks = itertools.cycle([random_transitions(rng, ADD_CHUNK) for _ in range(16)])
    prios = rng.uniform(0.01, 2.0, (1, REPLAY_BATCH))

    def filled(prioritized: bool) -> PrioritizedReplay:
        cfg = cfg_with(f"replay.capacity={REPLAY_CAPACITY}", f"replay.prioritized={str(prioritized).lower()}",
                       f"learner.batch_size={REPLAY_BATCH}")
        replay = PrioritizedReplay(cfg.replay, OBS_DIM, NUM_ACTIONS, REPLAY_BATCH, cfg.learner.replay_ratio, 1_000_000,
                                   seed=0)
        while replay.inserted < REPLAY_CAPACITY:
            replay.add(next(chunks))
        return replay

    per = filled(True)
    add_rate = timing.rate(lambda: per.add(next(chunks)), ADD_CHUNK)

    def sample_update() -> None:
        s = per.sample(1)
        per.update_priorities(s.indices, s.generations, prios)

    per_rate = timing.rate(sample_update)
    uniform = filled(False)
    uni_rate = timing.rate(lambda u=uniform: u.sample(1))
    del uniform

    tree = SumTree(REPLAY_CAPACITY)
    tree.update(np.arange(REPLAY_CAPACITY), rng.uniform(0.01, 2.0, REPLAY_CAPACITY))
    vals = rng.uniform(0.01, 2.0, REPLAY_BATCH)

    def tree_sample_update() -> None:
        tree.update(tree.sample(REPLAY_BATCH, rng), vals)

    tree_rate = timing.rate(tree_sample_update)
    cursor = itertools.count()
    ones = np.ones(ADD_CHUNK)

    def tree_add() -> None:
        start = next(cursor) * ADD_CHUNK
        tree.update((start + np.arange(ADD_CHUNK)) % REPLAY_CAPACITY, ones)

    tree_add_rate = timing.rate(tree_add, ADD_CHUNK)

    where = f"capacity {REPLAY_CAPACITY // 1000}k filled"
    report.add("replay", f"PER add, chunks of {ADD_CHUNK} ({where})", add_rate, "transitions/s", tree_add_rate,
               f"SumTree.update of {ADD_CHUNK} alone")
    report.add("replay", f"PER sample+update_priorities, B={REPLAY_BATCH}", per_rate, "calls/s", tree_rate,
               f"SumTree.sample+update of {REPLAY_BATCH} alone")
    report.add("replay", f"uniform sample, B={REPLAY_BATCH}", uni_rate, "calls/s",
               note=f"PER sample+update is {per_rate / uni_rate:.0%} of this")
    report.add("replay", f"SumTree.sample+update of {REPLAY_BATCH}", tree_rate, "calls/s")


# ----------------------------------------------------------------------------- 2. learner

def random_sampled_batch(rng: np.random.Generator, k: int, b: int) -> SampledBatch:
    flat = random_transitions(rng, k * b)
    data = TransitionBatch(*(a.reshape(k, b, *a.shape[1:]) for a in flat))
    idx = np.arange(k * b, dtype=np.int64).reshape(k, b)
    return SampledBatch(data, idx, idx.copy(), rng.uniform(0.1, 1.0, (k, b)).astype(np.float32))


def learner_rate(cfg: Config, timing: Timing) -> tuple[float, str]:
    """Updates per second of ``Learner.update`` on random [K, B] batches; and the device."""
    from a2cper_dist.runtime.learner import Learner

    learner = Learner(cfg, obs_dim=OBS_DIM, num_actions=NUM_ACTIONS)
    torch.set_num_threads(1)  # Learner sets learner.torch_threads (1 by default); keep the bench at 1 whatever it is
    k = cfg.learner.batches_per_call
    batch = random_sampled_batch(np.random.default_rng(1), k, cfg.learner.batch_size)
    return timing.rate(lambda: learner.update(batch), k), str(learner.device)


def learner_key(cfg: Config) -> tuple:
    return (cfg.network, cfg.learner.batch_size, cfg.learner.batches_per_call, cfg.learner.device)


def bench_learner(report: Report, timing: Timing, rates: dict[tuple, float]) -> str:
    device = "cpu"
    measured: dict[tuple[str, int], float] = {}
    for batch in LEARNER_BATCHES:
        for encoder in ENCODERS:
            cfg = cfg_with(f"network.encoder={encoder}", f"learner.batch_size={batch}")
            rate, device = learner_rate(cfg, timing)
            rates[learner_key(cfg)] = rate
            measured[(encoder, batch)] = rate
    k = Config().learner.batches_per_call
    for batch in LEARNER_BATCHES:
        for encoder in ENCODERS:
            rate = measured[(encoder, batch)]
            name = f"learner {encoder}, B={batch}, K={k}/call ({device})"
            if encoder == "mlp":
                report.add("learner", name, rate, "updates/s")
            else:
                report.add("learner", name, rate, "updates/s", measured[("mlp", batch)], "mlp encoder, same batch",
                           note="ratio = attention cost vs the no-attention ablation")
            report.add("learner", f"learner {encoder}, B={batch}: time per update", 1000.0 / rate, "ms/update")
    return device


# ----------------------------------------------------------------------------- 2b. wide observations

def wide_learner(features: int, encoder: str, *overrides: str) -> tuple[Any, SampledBatch]:
    """A default learner (with ``overrides``, ``section.field=value``) at ``features`` observation features, and a
    random batch for it."""
    from a2cper_dist.runtime.learner import Learner

    cfg = cfg_with(f"network.encoder={encoder}", "learner.device=cpu", *overrides)
    flat = random_transitions(np.random.default_rng(1), cfg.learner.batches_per_call * cfg.learner.batch_size)
    k, b = cfg.learner.batches_per_call, cfg.learner.batch_size
    rng = np.random.default_rng(2)
    wide = {"obs": rng.standard_normal((k * b, features), dtype=np.float32),
            "next_obs": rng.standard_normal((k * b, features), dtype=np.float32)}
    data = TransitionBatch(*(a.reshape(k, b, *a.shape[1:])
                             for a in (wide.get(name, a) for name, a in zip(TransitionBatch._fields, flat))))
    idx = np.arange(k * b, dtype=np.int64).reshape(k, b)
    batch = SampledBatch(data, idx, idx.copy(), np.ones((k, b), np.float32))
    return Learner(cfg, obs_dim=features, num_actions=NUM_ACTIONS), batch


def resident_bytes() -> int:
    """This process's resident memory now (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def peak_update_bytes(make: Any, calls: int) -> tuple[int, Any]:
    """The learner ``make()`` returns (with its batch), updated ``calls`` times: its peak resident bytes (polled every
    millisecond, over the process's own before it was built) and the learner."""
    import threading

    torch.set_num_threads(1)
    before = resident_bytes()
    peak, done = [before], threading.Event()

    def poll() -> None:
        while not done.wait(0.001):
            peak[0] = max(peak[0], resident_bytes())

    watcher = threading.Thread(target=poll, daemon=True)
    watcher.start()
    learner, batch = make()
    for _ in range(calls):
        learner.update(batch)
    done.set()
    watcher.join()
    return max(peak[0], resident_bytes()) - before, learner


def wide_child(features: int, encoder: str, calls: int) -> None:
    """In a fresh process: the learner's peak memory over ``calls`` update calls (``peak_update_bytes``), its
    attention form and its token count; prints them as JSON."""
    from a2cper_dist.nn import forms
    from a2cper_dist.nn.networks import group_size

    used, learner = peak_update_bytes(lambda: wide_learner(features, encoder), calls)
    size = group_size(features, learner.cfg.network.max_tokens)
    form = ("bilinear" if size == 1 and features <= forms.BILINEAR_MAX_TOKENS else "textbook") \
        if encoder == "attention" else "mlp"
    print(json.dumps({"bytes": used, "form": form, "tokens": -(-features // size)}))


def wide_memory(features: int, encoder: str, calls: int) -> dict[str, Any]:
    import subprocess

    code = f"from bench.run import wide_child; wide_child({features}, {encoder!r}, {calls})"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=BENCH_DIR.parent, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def interleaved_rates(learners: dict[Any, tuple[Any, SampledBatch]], timing: Timing) -> dict[Any, float]:
    """Updates/s of each learner, its windows taken in turn with the others' (so a busy machine slows all alike);
    the median over the windows."""
    for learner, batch in learners.values():
        for _ in range(timing.warmup):
            learner.update(batch)
    rates: dict[Any, list[float]] = {key: [] for key in learners}
    for _ in range(max(3, timing.windows)):
        for key, (learner, batch) in learners.items():
            calls, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < timing.seconds / 2:
                learner.update(batch)
                calls += 1
            rates[key].append(calls * learner.cfg.learner.batches_per_call / (time.perf_counter() - t0))
    return {key: statistics.median(v) for key, v in rates.items()}


def bench_wide(report: Report, timing: Timing, widths: tuple[int, ...] = WIDE_FEATURES) -> dict[str, Any]:
    """The update's cost and the learner's memory at F features, each beside the mlp encoder at the same F.

    The rates are measured in this process, in turn; the memory of each in a process of its own."""
    torch.set_num_threads(1)
    keys = [(f, enc) for f in widths for enc in ENCODERS]
    rates = interleaved_rates({key: wide_learner(*key) for key in keys}, timing)
    measured = {key: {**wide_memory(*key, calls=max(2, timing.warmup)), "rate": rates[key]} for key in keys}
    b = Config().learner.batch_size
    for f in widths:
        att, mlp = measured[(f, "attention")], measured[(f, "mlp")]
        shape = f"{att['form']}, {att['tokens']} tokens"
        report.add("wide", f"update, F={f}, attention ({shape}), B={b}", 1000.0 / att["rate"], "ms/update",
                   1000.0 / mlp["rate"], "mlp encoder, same F", note="ratio = attention cost vs the ablation")
        report.add("wide", f"learner memory, F={f}, attention ({shape})", att["bytes"] / 2 ** 20, "MiB",
                   mlp["bytes"] / 2 ** 20, "mlp encoder, same F", note="peak resident memory over the process's before")
    base = measured[(widths[0], "attention")]["rate"]
    for f in widths[1:]:
        report.add("wide", f"updates/s at F={f} against F={widths[0]} (attention)", measured[(f, "attention")]["rate"],
                   "updates/s", base, f"attention at F={widths[0]}", note="issue 19's goal: ratio >= 0.5 at F=64")
    return {f"{f}/{enc}": v for (f, enc), v in measured.items()}


# ----------------------------------------------------------------------------- 3. worker

def worker_rate(width: int, timing: Timing) -> float:
    """Env steps per second (every env.step call, autoreset steps included) of EnvWorker, acting with a
    learner's published weights (as in a run)."""
    from a2cper_dist.runtime.envs import check_env
    from a2cper_dist.runtime.learner import Learner
    from a2cper_dist.runtime.worker import EnvWorker

    cfg = cfg_with(f"run.env_id={ENV_ID}", f"worker.envs_per_worker={width}", "learner.compile=eager")
    info = check_env(ENV_ID)
    worker = EnvWorker(cfg, 0)
    worker.set_weights(Learner(cfg, info.encoder.dim, info.num_actions).publish())

    def step() -> None:
        worker.step()
        worker.take_chunks()

    try:
        return timing.rate(step, width)
    finally:
        worker.close()


def bare_vector_rate(width: int, timing: Timing) -> float:
    import gymnasium as gym

    envs = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID) for _ in range(width)])
    envs.reset(seed=list(range(width)))
    rng = np.random.default_rng(0)
    try:
        return timing.rate(lambda: envs.step(rng.integers(0, 2, width)), width)
    finally:
        envs.close()


def bench_worker(report: Report, timing: Timing, widths: tuple[int, ...]) -> dict[int, float]:
    torch.set_num_threads(1)
    rates = {}
    for width in widths:
        rate = worker_rate(width, timing)
        rates[width] = rate
        report.add("worker", f"EnvWorker step+take_chunks, {ENV_ID} x{width}", rate, "env steps/s",
                   bare_vector_rate(width, timing), f"bare SyncVectorEnv x{width}, random actions")
    return rates


# ----------------------------------------------------------------------------- 4. system

def system_config(steps: int) -> Config:
    return cfg_with(f"run.env_id={ENV_ID}", "worker.num_workers=2", f"run.total_env_steps={steps}",
                    "run.early_stop=false")


def progress_rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def bench_system(report: Report, cfg: Config, standalone: float, worker_rates: dict[int, float],
                 echo: Callable[[str], None]) -> dict[str, Any]:
    from a2cper_dist.runtime.driver import Driver
    from a2cper_dist.runtime.envs import check_env

    with tempfile.TemporaryDirectory(prefix="a2cper-bench-") as tmp:
        run_dir = Path(tmp) / "system"
        t0 = time.perf_counter()
        summary = Driver(cfg, check_env(cfg.run.env_id, cfg.env), run_dir, echo=echo).run()
        wall = time.perf_counter() - t0
        rows = progress_rows(run_dir)
    last = rows[-1] if rows else {}
    lags = [float(r["policy_lag"]) for r in rows if r.get("policy_lag") not in (None, "")]
    w = cfg.worker
    steps_s = float(summary["env_steps_per_second"])
    upd_s = float(summary["updates_per_second"])
    busy = float(summary["learner_busy_fraction"])
    lag = float(last["policy_lag"]) if last.get("policy_lag") not in (None, "") else None
    tag = f"{w.num_workers} workers x{w.envs_per_worker}, {summary['env_steps']:,} steps"
    # Two ceilings. The workers' own speed; and the rate limiter: an insert waits unless
    # updates >= replay_ratio * (inserts - min_size) - rate_tolerance, so with the learner at its
    # standalone rate, N env steps take at least ((N - min_size) * ratio - tolerance) / rate seconds.
    n = float(summary["env_steps"])
    workers_cap = w.num_workers * worker_rates[w.envs_per_worker]
    rp, lc = cfg.replay, cfg.learner
    learner_s = max(0.0, ((n - rp.min_size) * lc.replay_ratio - rp.rate_tolerance) / standalone)
    if learner_s > n / workers_cap:
        cap, cap_is = n / learner_s, (f"learner-bound: {n:,.0f} steps in {learner_s:.1f} s at the standalone "
                                      f"learner rate (rate limiter); {w.num_workers} x EnvWorker: {fmt(workers_cap)}")
    else:
        cap, cap_is = workers_cap, f"{w.num_workers} x standalone EnvWorker x{w.envs_per_worker} (learner not binding)"
    report.add("system", f"env steps/s ({tag})", steps_s, "env steps/s", cap, cap_is)
    report.add("system", f"learner updates/s in system (B={cfg.learner.batch_size}, {cfg.network.encoder})", upd_s,
               "updates/s", standalone, "standalone Learner, same config", note="goal >= 80%")
    if busy > 0:
        # summary.json has the busy fraction of the learner's own wall time, not busy seconds: the learner
        # started a little before the training clock, so this slightly overestimates.
        report.add("system", "learner updates per busy second (estimate)", upd_s / busy, "updates/s", standalone,
                   "standalone Learner, same config", note="updates/s / busy fraction; excludes waiting")
    report.add("system", "learner busy fraction", busy, "fraction", 1.0, "learner always training")
    report.add("system", "updates per env step", summary["updates"] / max(n, 1), "updates/step",
               lc.replay_ratio * max(0.0, n - rp.min_size) / max(n, 1),
               f"rate limiter target: replay_ratio {lc.replay_ratio:g} x (steps - min_size {rp.min_size}) / steps")
    report.add("system", "policy lag (last progress row)", lag, "updates", float(cfg.learner.publish_every),
               "learner.publish_every", note="learner updates minus those of each worker's weights")
    report.add("system", "policy lag (median of progress rows)", statistics.median(lags) if lags else None, "updates",
               float(cfg.learner.publish_every), "learner.publish_every",
               note=f"{len(lags)} rows; the last one follows the workers' end of budget")
    bare = bare_ray_startup()
    report.add("system", "start-up: Driver start to the first env step", summary.get("startup_seconds"), "s",
               bare, "fresh interpreter: ray.init + 4 empty actors ready (what Ray itself takes)",
               note="the actors build envs; the learner imports torch, builds networks, compiles in the background")
    keys = ("status", "env_steps", "updates", "train_seconds", "wall_seconds", "env_steps_per_second",
            "updates_per_second", "learner_busy_fraction", "learner_device", "eval_return_mean", "solved")
    return {"summary": {k: summary.get(k) for k in keys}, "progress_rows": rows, "bench_wall_seconds": wall}


BARE_RAY = """
import time, ray
t0 = time.perf_counter()
ray.init(address="local", _node_ip_address="127.0.0.2", num_cpus=2, include_dashboard=False, logging_level="warning")
A = ray.remote(num_cpus=0.25)(type("A", (), {"ready": lambda self: True}))
actors = [A.remote() for _ in range(4)]
ray.get([a.ready.remote() for a in actors])
print(time.perf_counter() - t0)
ray.shutdown()
"""


def bare_ray_startup() -> float | None:
    """Seconds for an embedded Ray and 4 trivial actors, in a fresh interpreter (the floor under start-up)."""
    import subprocess

    out = subprocess.run([sys.executable, "-c", BARE_RAY], capture_output=True, text=True, timeout=300)
    try:
        return float(out.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return None


# ----------------------------------------------------------------------------- output

def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    v = float(v)
    if v != v:
        return "nan"
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    return f"{v:.3g}"


def table(rows: list[dict[str, Any]]) -> str:
    head = ["row", "value", "unit", "reference", "ratio", "reference is / note"]
    body = []
    section = None
    for r in rows:
        if r["section"] != section:
            section = r["section"]
            body.append([f"[{section}]", "", "", "", "", ""])
        ratio = "-" if r["ratio"] is None else f"{100 * r['ratio']:.0f}%"
        ref_is = "; ".join(x for x in (r["reference_is"], r["note"]) if x)
        body.append([r["name"], fmt(r["value"]), r["unit"], fmt(r["reference"]), ratio, ref_is])
    widths = [max(len(str(x[i])) for x in [head, *body]) for i in range(len(head))]
    align = ["<", ">", "<", ">", ">", "<"]

    def line(cells: list[str]) -> str:
        return "  ".join(f"{c:{a}{w}}" for c, a, w in zip(cells, align, widths)).rstrip()

    rule = "  ".join("-" * w for w in widths)
    return "\n".join([line(head), rule, *(line(b) for b in body)])


def environment(device: str) -> dict[str, Any]:
    from a2cper_dist.persist.rundir import versions

    return {"versions": versions(), "cpu_count": os.cpu_count(), "machine": platform.machine(),
            "torch_threads": torch.get_num_threads(), "learner_device": device,
            "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="tiny sizes for smoke testing (numbers not meaningful)")
    p.add_argument("--skip-system", action="store_true", help="skip the Ray system run")
    p.add_argument("--system-steps", type=int, default=None,
                   help="env-step budget of the system run (default 15000; 3000 with --quick)")
    p.add_argument("--no-cold-compile", action="store_true",
                   help="skip the cold and warm compile-seconds rows (a cold compile takes tens of seconds)")
    p.add_argument("--out", default=None, help="JSON path (default bench/results/bench-<timestamp>.json)")
    args = p.parse_args(argv)

    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else BENCH_DIR / "results" / f"bench-{stamp}.json"
    timing = Timing(0.15, 1, 2) if args.quick else Timing(1.5, 3, 5)
    steps = args.system_steps or (3_000 if args.quick else 15_000)
    torch.set_num_threads(1)

    def echo(line: str) -> None:
        print(f"  {line}", file=sys.stderr, flush=True)

    report = Report()
    learner_rates: dict[tuple, float] = {}
    t0 = time.perf_counter()
    echo("replay ...")
    bench_replay(report, timing)
    echo("learner ...")
    device = bench_learner(report, timing, learner_rates)
    echo("wide observations ...")
    wide = bench_wide(report, timing)
    echo("images ...")
    from bench import images as images_bench

    images = images_bench.bench_images(report, timing)
    echo("update vs SB3 DQN ...")
    from bench import update as update_bench

    update = update_bench.measure(*((0.15, 1, 0.3) if args.quick else (1.5, 5, 3.0)))
    compile_times = None if args.quick or args.no_cold_compile else update_bench.cold_and_warm()
    update_bench.add_rows(report, update, compile_times)
    sys_cfg = system_config(steps)
    widths = tuple(sorted({*WORKER_WIDTHS, sys_cfg.worker.envs_per_worker}))
    echo("metrics ...")
    bench_metrics(report, timing)
    echo("worker ...")
    worker_rates = bench_worker(report, timing, widths)
    system: dict[str, Any] | None = None
    if not args.skip_system:
        # Under Ray learner.compile=auto compiles in the background, so the system trains compiled
        # once it is ready: its standalone reference is the same config compiled.
        compiled_cfg = cfg_with(f"run.env_id={ENV_ID}", "learner.compile=blocking")
        standalone, _ = learner_rate(compiled_cfg, timing)
        report.add("learner", f"learner attention, B={compiled_cfg.learner.batch_size}, compiled (cpu)", standalone,
                   "updates/s", learner_rates.get(learner_key(sys_cfg)), "the same learner eager",
                   note="the system run's reference (it compiles in the background)")
        echo(f"system: {ENV_ID}, {sys_cfg.worker.num_workers} workers, {steps:,} env steps, Ray ...")
        try:
            system = bench_system(report, sys_cfg, standalone, worker_rates, echo)
        except Exception as exc:  # keep the micro-benchmarks' results
            traceback.print_exc()
            system = {"error": f"{type(exc).__name__}: {exc}"}
            report.add("system", "system run FAILED", None, "", note=system["error"])

    doc = {"timestamp": stamp, "argv": sys.argv[1:], "quick": args.quick,
           "timing": {"window_seconds": timing.seconds, "windows": timing.windows, "warmup_calls": timing.warmup},
           "environment": environment(device), "rows": report.rows,
           "update": update, "compile_seconds": compile_times, "wide": wide, "images": images,
           "system": system, "system_config": sys_cfg.to_dict() if system is not None else None,
           "bench_seconds": round(time.perf_counter() - t0, 1)}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=2) + "\n")
    title = "a2cper_dist benchmarks" + (" (--quick: tiny sizes, numbers not meaningful)" if args.quick else "")
    print(f"\n{title}\n")
    print(table(report.rows))
    print(f"\nratio = value / reference. JSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
