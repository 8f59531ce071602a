"""Evaluation episodes on the driver's own env copies, batched over episodes. No Ray.

``run_episodes`` is the one episode loop: the driver's greedy ``Evaluator`` and
``python -m a2cper_dist.evaluate`` (stochastic acting, video frames, attention states)
both run it. Every episode ends: one that neither terminates nor is truncated by the env is
cut at a cap (the env's own ``max_episode_steps``, else ``eval.max_episode_steps``), and the
result counts the episodes cut there (``capped``), so a caller can say so.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple, Protocol

import gymnasium as gym
import numpy as np

from a2cper_dist.config import EvalConfig
from a2cper_dist.nn.policy import ActingPolicy
from a2cper_dist.runtime.envs import EnvInfo, make_env_fn

ActFn = Callable[[np.ndarray], np.ndarray]
"""Encoded observations [E, F] float32 -> action indices [E] (0-based, before ``action_start``)."""
ObserveFn = Callable[[np.ndarray, np.ndarray], None]
"""Called with (episode indices [E], their encoded observations [E, F]) before each batched action."""


class GreedyPolicy(Protocol):
    """What ``Evaluator.run`` needs of a policy besides an ``ActingPolicy`` (``reference``'s SB3 wrapper)."""

    def greedy(self, obs: np.ndarray) -> np.ndarray: ...


class EvalResult(NamedTuple):
    mean: float
    std: float
    returns: list[float]
    lengths: list[int]
    capped: int = 0
    """Episodes cut at the step cap (``episode_cap``) before the env ended them."""


def episode_cap(info: EnvInfo, fallback: int | None = None) -> int:
    """The step cap of an evaluation episode: the env's own time limit, else ``fallback``
    (a run's ``eval.max_episode_steps``; by default that field's default)."""
    if info.max_episode_steps:
        return int(info.max_episode_steps)
    return int(fallback if fallback is not None else EvalConfig().max_episode_steps)


def capped_line(result: EvalResult, cap: int) -> str:
    """The line that says an evaluation's episodes were cut at the cap (the env has no time limit of its own)."""
    return (f"{result.capped} of {len(result.returns)} evaluation episode(s) cut at {cap:,} steps: the env ended "
            "them neither by termination nor by its own time limit (eval.max_episode_steps)")


def run_episodes(info: EnvInfo, envs: Sequence[gym.Env], seeds: Sequence[int], act: ActFn,
                 observe: ObserveFn | None = None, after_step: Callable[[int], None] | None = None,
                 max_steps: int | None = None) -> EvalResult:
    """Runs one episode in each env side by side, episode i reset with ``seeds[i]``, until all end
    or reach ``max_steps`` steps.

    Args:
        info: the env's spaces (observation encoder, ``action_start``).
        envs: one env per episode.
        seeds: reset seed of each episode.
        act: the policy, batched over the episodes still running.
        observe: sees every state an action is taken in (attention maps).
        after_step: called with the episode index after each of its steps and after its reset
            (video frames).
        max_steps: the cap on each episode's steps (default: ``episode_cap(info)``).

    Returns:
        The mean and std of the returns, each episode's return and length, and how many were capped.
    """
    cap = episode_cap(info) if max_steps is None else max_steps
    if cap < 1:
        raise ValueError(f"max_steps must be >= 1, got {cap}")
    n = len(envs)
    obs = [env.reset(seed=int(s))[0] for env, s in zip(envs, seeds)]
    if after_step is not None:
        for i in range(n):
            after_step(i)
    returns, lengths = np.zeros(n), np.zeros(n, np.int64)
    active = np.ones(n, bool)
    capped = 0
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
            elif lengths[i] >= cap:
                active[i], capped = False, capped + 1
    return EvalResult(float(returns.mean()), float(returns.std()), returns.tolist(), lengths.tolist(), capped)


class Evaluator:
    """Runs ``episodes`` greedy episodes side by side, episode i reset with ``seeds[i]`` (by default
    ``first_seed + i``; a run passes ``seeding.eval_seeds``), each capped at ``episode_cap(info,
    max_episode_steps)`` steps."""

    def __init__(self, info: EnvInfo, episodes: int, first_seed: int = 0, seeds: Sequence[int] | None = None,
                 max_episode_steps: int | None = None) -> None:
        self.info = info
        self.cap = episode_cap(info, max_episode_steps)
        make = make_env_fn(info.env_id, info.env_cfg)
        self.envs = [make() for _ in range(episodes)]
        self.seeds = list(seeds) if seeds is not None else [first_seed + i for i in range(episodes)]
        if len(self.seeds) != episodes:
            raise ValueError(f"{episodes} episodes need as many seeds, got {len(self.seeds)}")

    def run(self, policy: ActingPolicy | GreedyPolicy) -> EvalResult:
        return run_episodes(self.info, self.envs, self.seeds, policy.greedy, max_steps=self.cap)

    def close(self) -> None:
        for env in self.envs:
            env.close()
