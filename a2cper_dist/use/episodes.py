"""Evaluation episodes on the driver's own env copies, batched over episodes. No Ray.

``run_episodes`` is the one episode loop: the driver's greedy ``Evaluator`` and
``python -m a2cper_dist.evaluate`` (stochastic acting, video frames, attention states)
both run it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import gymnasium as gym
import numpy as np

from a2cper_dist.nn.policy import ActingPolicy
from a2cper_dist.runtime.envs import EnvInfo, make_env_fn

ActFn = Callable[[np.ndarray], np.ndarray]
"""Encoded observations [E, F] float32 -> action indices [E] (0-based, before ``action_start``)."""
ObserveFn = Callable[[np.ndarray, np.ndarray], None]
"""Called with (episode indices [E], their encoded observations [E, F]) before each batched action."""


class EvalResult(NamedTuple):
    mean: float
    std: float
    returns: list[float]
    lengths: list[int]


def run_episodes(info: EnvInfo, envs: Sequence[gym.Env], seeds: Sequence[int], act: ActFn,
                 observe: ObserveFn | None = None, after_step: Callable[[int], None] | None = None) -> EvalResult:
    """Runs one episode in each env side by side, episode i reset with ``seeds[i]``, until all end.

    Args:
        info: the env's spaces (observation encoder, ``action_start``).
        envs: one env per episode.
        seeds: reset seed of each episode.
        act: the policy, batched over the episodes still running.
        observe: sees every state an action is taken in (attention maps).
        after_step: called with the episode index after each of its steps and after its reset
            (video frames).

    Returns:
        The mean and std of the returns, and each episode's return and length.
    """
    n = len(envs)
    obs = [env.reset(seed=int(s))[0] for env, s in zip(envs, seeds)]
    if after_step is not None:
        for i in range(n):
            after_step(i)
    returns, lengths = np.zeros(n), np.zeros(n, np.int64)
    active = np.ones(n, bool)
    while active.any():
        idx = np.flatnonzero(active)
        x = info.encoder(np.stack([obs[i] for i in idx]))
        if observe is not None:
            observe(idx, x)
        actions = act(x)
        for i, a in zip(idx.tolist(), actions):
            obs[i], r, term, trunc, _ = envs[i].step(int(a) + info.action_start)
            returns[i] += r
            lengths[i] += 1
            if after_step is not None:
                after_step(i)
            if term or trunc:
                active[i] = False
    return EvalResult(float(returns.mean()), float(returns.std()), returns.tolist(), lengths.tolist())


class Evaluator:
    """Runs ``episodes`` greedy episodes side by side, episode i reset with ``seeds[i]`` (by default
    ``first_seed + i``; a run passes ``seeding.eval_seeds``)."""

    def __init__(self, info: EnvInfo, episodes: int, first_seed: int = 0, seeds: Sequence[int] | None = None) -> None:
        self.info = info
        make = make_env_fn(info.env_id)
        self.envs = [make() for _ in range(episodes)]
        self.seeds = list(seeds) if seeds is not None else [first_seed + i for i in range(episodes)]
        if len(self.seeds) != episodes:
            raise ValueError(f"{episodes} episodes need as many seeds, got {len(self.seeds)}")

    def run(self, policy: ActingPolicy) -> EvalResult:
        return run_episodes(self.info, self.envs, self.seeds, policy.greedy)

    def close(self) -> None:
        for env in self.envs:
            env.close()
