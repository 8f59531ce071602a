"""A latency-bound benchmark env: CartPole's dynamics, and a fixed wait in every step that uses no CPU.

It stands for a simulator in another process, a game server or a robot: the env step costs
wall time, not this process's CPU, so adding env workers (or async env copies) should add
throughput until the data path's own CPU runs out. Train on it with
``--env a2cper_dist.research.latency_env:LatencyCartPole-v1``: importing this module registers
the id, and it lives in the package (not in ``bench/``) so that every Ray worker, on this
machine or in a cluster's container, imports it from the installed package without a
``runtime_env`` shipping a working directory.
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

ENV_ID = "LatencyCartPole-v1"
"""The registered id (``module:EnvId`` form: ``a2cper_dist.research.latency_env:LatencyCartPole-v1``)."""
STEP_SECONDS = 0.004
"""The wait in every step by default (4 ms: about 250 steps/s for one env copy)."""


class LatencyCartPole(CartPoleEnv):
    """CartPole-v1 whose ``step`` also sleeps ``step_seconds`` (``time.sleep``: the CPU stays free)."""

    def __init__(self, step_seconds: float = STEP_SECONDS, **kwargs: Any) -> None:
        if not step_seconds >= 0:
            raise ValueError(f"step_seconds must be >= 0, got {step_seconds}")
        super().__init__(**kwargs)
        self.step_seconds = float(step_seconds)

    def step(self, action: Any) -> tuple:
        if self.step_seconds:
            time.sleep(self.step_seconds)
        return super().step(action)


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=LatencyCartPole, max_episode_steps=500, reward_threshold=475.0,
                 kwargs={"step_seconds": STEP_SECONDS})
