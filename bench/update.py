"""One A2CPER update against one Stable-Baselines3 DQN gradient step, and what compiling costs.

    python -m bench.update              # the rows alone (bench.run includes them)
    python -m bench.update --no-cold    # skip the cold compile (tens of seconds)

The protocol is ``shared/peers/update_vs_sb3.py`` (copied in ``bench/peers/``): the default
A2CPER learner (K=4 batches of 128 per call, one torch thread, CPU) against SB3's DQN with the
zoo's CartPole settings (256x256 MLP, batch 64, sampling included), in the same process, in
alternating windows so that machine noise hits both. The compiled learner is the same config
with ``learner.compile=blocking``. Compile seconds are measured in fresh interpreters: cold with
an empty inductor cache, warm with the cache the cold one filled.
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
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from a2cper_dist import config as config_mod
from a2cper_dist.runtime.types import SampledBatch, TransitionBatch

K, B, F, A = 4, 128, 4, 2


def _sampled() -> SampledBatch:
    rng = np.random.default_rng(0)
    data = TransitionBatch(rng.standard_normal((K, B, F), dtype=np.float32), rng.integers(0, A, (K, B)),
                           rng.standard_normal((K, B), dtype=np.float32),
                           rng.standard_normal((K, B, F), dtype=np.float32),
                           np.full((K, B), 0.97, np.float32), np.zeros((K, B), np.float32),
                           np.full((K, B, A), 0.5, np.float32))
    return SampledBatch(data, np.zeros((K, B), np.int64), np.zeros((K, B), np.int64), np.ones((K, B), np.float32))


def _sb3_step() -> Callable[[], int] | None:
    """32 gradient steps of SB3's DQN (zoo CartPole settings) per call, or None without stable-baselines3."""
    try:
        import gymnasium as gym
        from stable_baselines3 import DQN
    except ImportError:
        return None
    dqn = DQN("MlpPolicy", gym.make("CartPole-v1"), learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
              learning_starts=1000, gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
              exploration_fraction=0.16, exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256]), seed=0,
              verbose=0, device="cpu")
    dqn.learn(2000)

    def step() -> int:
        dqn.train(gradient_steps=32, batch_size=64)
        return 32
    return step


def _windows(fns: dict[str, Callable[[], int]], seconds: float, rounds: int, warmup_s: float) -> dict[str, float]:
    """Median ms per unit of work of each function, timed in alternating windows."""
    for fn in fns.values():
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < warmup_s:
            fn()
    per: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(rounds):
        for name, fn in fns.items():
            n, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                n += fn()
            per[name].append((time.perf_counter() - t0) / n * 1e3)
    return {name: statistics.median(v) for name, v in per.items()}


def measure(seconds: float = 1.5, rounds: int = 5, warmup_s: float = 3.0) -> dict[str, Any]:
    """ms per update of the eager and the compiled learner, and of SB3's step (None without SB3)."""
    from a2cper_dist.runtime.learner import Learner

    torch.set_num_threads(1)
    sampled = _sampled()
    eager = Learner(config_mod.load(None, ["learner.compile=eager", "learner.device=cpu"]), F, A)
    t0 = time.perf_counter()
    compiled = Learner(config_mod.load(None, ["learner.compile=blocking", "learner.device=cpu"]), F, A)
    compile_here = time.perf_counter() - t0
    torch.set_num_threads(1)

    def update(learner: Any) -> Callable[[], int]:
        def run() -> int:
            learner.update(sampled)
            return K
        return run

    fns = {"eager": update(eager), "compiled": update(compiled)}
    sb3 = _sb3_step()
    if sb3 is not None:
        fns["sb3"] = sb3
    ms = _windows(fns, seconds, rounds, warmup_s)
    return {"a2cper_eager_ms": ms["eager"], "a2cper_compiled_ms": ms["compiled"], "sb3_dqn_ms": ms.get("sb3"),
            "compile_status": compiled.algo.compile_status(), "compile_seconds_this_process": compile_here}


COMPILE_SNIPPET = """
import json, time, torch
from a2cper_dist import config
from a2cper_dist.runtime.learner import Learner
t0 = time.perf_counter()
learner = Learner(config.load(None, ["learner.compile=blocking", "learner.device=cpu"]), 4, 2)
print(json.dumps({"seconds": time.perf_counter() - t0, "status": learner.algo.compile_status()}))
"""


def compile_seconds(cache_dir: str) -> dict[str, Any]:
    """Seconds to build the default learner with a blocking compile, in a fresh interpreter using ``cache_dir``."""
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache_dir}
    out = subprocess.run([sys.executable, "-c", COMPILE_SNIPPET], env=env, capture_output=True, text=True, timeout=900)
    if out.returncode != 0:
        return {"seconds": None, "status": f"failed: {out.stderr.strip().splitlines()[-1:]}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def cold_and_warm() -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="a2cper-inductor-") as cache:
        cold = compile_seconds(cache)
        warm = compile_seconds(cache)
    return {"cold": cold, "warm": warm}


def add_rows(report: Any, result: dict[str, Any], compile_times: dict[str, Any] | None) -> None:
    """The update rows (and the compile rows) into ``bench.run``'s report."""
    sb3 = result["sb3_dqn_ms"]
    ref_is = "SB3 DQN gradient step, zoo CartPole (256x256, B=64), same process" if sb3 else ""
    note = "" if sb3 else "stable-baselines3 not installed: no reference"
    report.add("update", "A2CPER update, B=128, 1 thread, eager", result["a2cper_eager_ms"], "ms/update", sb3, ref_is,
               note=note or "goal: ratio <= 100%")
    report.add("update", "A2CPER update, B=128, 1 thread, compiled", result["a2cper_compiled_ms"], "ms/update", sb3,
               ref_is, note=note or f"goal: ratio <= 100%; {result['compile_status']}")
    if compile_times:
        cold, warm = compile_times["cold"], compile_times["warm"]
        report.add("update", "compile seconds, cold (empty inductor cache)", cold["seconds"], "s",
                   note=f"fresh interpreter; {cold['status']}")
        report.add("update", "compile seconds, warm (cache filled by the cold run)", warm["seconds"], "s",
                   note=f"fresh interpreter; {warm['status']}")


def main(argv: list[str] | None = None) -> int:
    from bench.run import Report, table

    p = argparse.ArgumentParser(prog="python -m bench.update", description=__doc__.splitlines()[0])
    p.add_argument("--no-cold", action="store_true", help="skip the cold and warm compile measurements")
    args = p.parse_args(argv)
    report = Report()
    add_rows(report, measure(), None if args.no_cold else cold_and_warm())
    print(table(report.rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
