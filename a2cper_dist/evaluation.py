"""Greedy evaluation on the driver's own env copies, batched over episodes. No Ray."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from a2cper_dist.envs import EnvInfo, make_env_fn
from a2cper_dist.policy import ActingPolicy


class EvalResult(NamedTuple):
    mean: float
    std: float
    returns: list[float]
    lengths: list[int]


class Evaluator:
    """Runs ``episodes`` greedy episodes side by side, episode i seeded ``first_seed + i``."""

    def __init__(self, info: EnvInfo, episodes: int, first_seed: int) -> None:
        self.info = info
        make = make_env_fn(info.env_id)
        self.envs = [make() for _ in range(episodes)]
        self.seeds = [first_seed + i for i in range(episodes)]

    def run(self, policy: ActingPolicy) -> EvalResult:
        n = len(self.envs)
        obs = [env.reset(seed=s)[0] for env, s in zip(self.envs, self.seeds)]
        returns, lengths = np.zeros(n), np.zeros(n, np.int64)
        active = np.ones(n, bool)
        while active.any():
            idx = np.flatnonzero(active)
            actions = policy.greedy(self.info.encoder(np.stack([obs[i] for i in idx])))
            for i, a in zip(idx, actions):
                obs[i], r, term, trunc, _ = self.envs[i].step(int(a) + self.info.action_start)
                returns[i] += r
                lengths[i] += 1
                if term or trunc:
                    active[i] = False
        return EvalResult(float(returns.mean()), float(returns.std()), returns.tolist(), lengths.tolist())

    def close(self) -> None:
        for env in self.envs:
            env.close()
