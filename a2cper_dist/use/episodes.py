"""Evaluation episodes on the driver's own env copies, batched over episodes. No Ray.

``run_episodes`` is the one episode loop: the driver's greedy ``Evaluator`` and
``python -m a2cper_dist.evaluate`` (stochastic acting, video frames, attention states)
both run it. Every episode ends: one that neither terminates nor is truncated by the env is
cut at a cap (the env's own ``max_episode_steps``, else ``eval.max_episode_steps``), and the
result counts the episodes cut there (``capped``), so a caller can say so.

The driver's evaluations also stop as soon as their mean can no longer reach the env's reward
threshold (``best_possible_mean``): a run's evaluations of a policy that is not there yet cost
a fraction of their episodes, and "solved" is still the mean of every episode, run to its end.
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


MAX_STEP_REWARD = {"CartPole-v0": 1.0, "CartPole-v1": 1.0, "LatencyCartPole-v1": 1.0, "Acrobot-v1": 0.0,
                   "MountainCar-v0": 0.0}
"""An upper bound on one step's reward, for the envs whose reward definition gives one (CartPole: 1 per step;
Acrobot: -1 or 0; MountainCar: -1): what ``Evaluator`` assumes of every step an episode has left when it
stops early. An env not listed runs every evaluation to the end."""


class EvalResult(NamedTuple):
    mean: float
    std: float
    returns: list[float]
    lengths: list[int]
    capped: int = 0
    """Episodes cut at the step cap (``episode_cap``) before the env ended them."""
    stopped: bool = False
    """Stopped once the mean could no longer reach the threshold (``run_episodes``' ``threshold``). The episodes
    still running count with their returns and lengths so far: ``mean`` is then a lower bound of the full
    evaluation's, and ``best_possible_mean`` its upper bound, below the threshold."""


def best_possible_mean(returns: np.ndarray, lengths: np.ndarray, active: np.ndarray, cap: int,
                       max_step_reward: float) -> float:
    """The highest mean return the episodes can still end with: each running one earning ``max_step_reward``
    (at least 0) on every step it has left to ``cap``.

    Args:
        returns, lengths: [n] each episode's return and steps so far.
        active: [n] the episodes still running.
        cap: the most steps an episode can take.
        max_step_reward: an upper bound on one step's reward.
    """
    left = np.where(active, cap - lengths, 0)
    return float((returns.sum() + max(max_step_reward, 0.0) * left.sum()) / len(returns))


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
                 max_steps: int | None = None, threshold: float | None = None,
                 max_step_reward: float | None = None) -> EvalResult:
    """Runs one episode in each env side by side, episode i reset with ``seeds[i]``, until all end
    or reach ``max_steps`` steps, or (with ``threshold`` and ``max_step_reward``) until the mean of
    all of them can no longer reach ``threshold`` (``EvalResult.stopped``).

    Args:
        info: the env's spaces (observation encoder, ``action_start``).
        envs: one env per episode.
        seeds: reset seed of each episode.
        act: the policy, batched over the episodes still running.
        observe: sees every state an action is taken in (attention maps).
        after_step: called with the episode index after each of its steps and after its reset
            (video frames).
        max_steps: the cap on each episode's steps (default: ``episode_cap(info)``).
        threshold: the mean return the caller asks whether the episodes reach (a run's reward threshold).
        max_step_reward: an upper bound on one step's reward (``MAX_STEP_REWARD``); None: never stops early.

    Returns:
        The mean and std of the returns, each episode's return and length, how many were capped, and
        whether it stopped early.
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
    capped, stopped = 0, False
    can_stop = threshold is not None and max_step_reward is not None
    while active.any() and not stopped:
        idx = np.flatnonzero(active)
        x = info.encoder.encode_list([obs[i] for i in idx])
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
        if can_stop and active.any():
            assert threshold is not None and max_step_reward is not None
            stopped = best_possible_mean(returns, lengths, active, cap, max_step_reward) < threshold
    return EvalResult(float(returns.mean()), float(returns.std()), returns.tolist(), lengths.tolist(), capped,
                      stopped)


class Evaluator:
    """Runs ``episodes`` greedy episodes side by side, episode i reset with ``seeds[i]`` (by default
    ``first_seed + i``; a run passes ``seeding.eval_seeds``), each capped at ``episode_cap(info,
    max_episode_steps)`` steps."""

    def __init__(self, info: EnvInfo, episodes: int, first_seed: int = 0, seeds: Sequence[int] | None = None,
                 max_episode_steps: int | None = None) -> None:
        self.info = info
        self.cap = episode_cap(info, max_episode_steps)
        self.max_step_reward = MAX_STEP_REWARD.get(info.env_id)
        """None for an env not in ``MAX_STEP_REWARD``: its evaluations never stop early."""
        make = make_env_fn(info.env_id, info.env_cfg)
        self.envs = [make() for _ in range(episodes)]
        self.seeds = list(seeds) if seeds is not None else [first_seed + i for i in range(episodes)]
        if len(self.seeds) != episodes:
            raise ValueError(f"{episodes} episodes need as many seeds, got {len(self.seeds)}")

    def run(self, policy: ActingPolicy | GreedyPolicy, stop_early: bool = False) -> EvalResult:
        """All the episodes, or with ``stop_early`` until their mean can no longer reach the env's reward
        threshold (``EvalResult.stopped``)."""
        return run_episodes(self.info, self.envs, self.seeds, policy.greedy, max_steps=self.cap,
                            threshold=self.info.reward_threshold,
                            max_step_reward=self.max_step_reward if stop_early else None)

    def close(self) -> None:
        for env in self.envs:
            env.close()
