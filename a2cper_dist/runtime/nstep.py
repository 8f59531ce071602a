"""Builds n-step transitions from a vector env's steps, vectorized over envs. No Ray."""

from __future__ import annotations

import numpy as np

from a2cper_dist.nn.features import obs_dtype
from a2cper_dist.nn.numpy_maths import n_step_discounts
from a2cper_dist.runtime.types import TransitionBatch


class NStepBuilder:
    """Turns per-step data of E envs into n-step transitions.

    Call ``add`` once per vector step with the data of that step. Envs whose
    ``valid`` flag is False (gymnasium's autoreset step after an episode end)
    contribute nothing. A transition is emitted once n steps of it are known,
    or early, with a shorter horizon, when its episode ends: ``terminated``
    ends bootstrapping, a truncation does not.
    """

    def __init__(self, num_envs: int, obs_dim: int, n: int, gamma: float, num_actions: int) -> None:
        self.E, self.n, self.gamma = num_envs, n, gamma
        self.obs_dtype = obs_dtype(obs_dim)  # uint8 for an image: no float copy
        self.obs: np.ndarray = np.zeros((n, num_envs, obs_dim), self.obs_dtype)
        self.action = np.zeros((n, num_envs), np.int64)
        self.reward = np.zeros((n, num_envs), np.float64)
        self.mu = np.zeros((n, num_envs, num_actions), np.float32)
        self.count = np.zeros(num_envs, np.int64)
        self.t = 0
        self.powers = n_step_discounts(gamma, n)

    def add(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray, next_obs: np.ndarray,
            terminated: np.ndarray, truncated: np.ndarray, mu: np.ndarray, valid: np.ndarray) -> TransitionBatch | None:
        """Records one vector step; returns the transitions it completes (or None).

        Args:
            obs, next_obs: [E, F] encoded observations before and after the step (float32, or an image's uint8).
            action, reward: [E] action taken, reward received.
            mu: [E, A] the behaviour policy's probabilities at ``obs``.
            terminated, truncated: [E] bool flags of this step.
            valid: [E] bool, False where this step was an autoreset (not a transition).
        """
        slot = self.t % self.n
        self.t += 1
        self.obs[slot], self.action[slot], self.reward[slot], self.mu[slot] = obs, action, reward, mu
        self.count = np.where(valid, self.count + 1, 0)
        done = valid & (terminated | truncated)
        full = valid & ~done & (self.count == self.n)
        out = []
        if np.any(full):
            envs = np.flatnonzero(full)
            slots = (self.t - self.n + np.arange(self.n)) % self.n  # oldest first
            rewards = self.reward[slots][:, envs]  # [n, k]
            out.append(self._batch(
                obs=self.obs[slots[0], envs], action=self.action[slots[0], envs],
                reward=self.powers[: self.n] @ rewards, next_obs=next_obs[envs],
                discount=np.full(len(envs), self.powers[self.n]), terminated=np.zeros(len(envs)),
                mu=self.mu[slots[0], envs]))
            self.count[envs] -= 1
        for e in np.flatnonzero(done):
            c = int(self.count[e])
            slots = (self.t - c + np.arange(c)) % self.n  # the c pending steps, oldest first
            r = self.reward[slots, e]
            # Return from pending step j onwards: sum_{k>=j} gamma^(k-j) r_k.
            horizon = c - np.arange(c)
            returns = np.array([self.powers[: h] @ r[c - h :] for h in horizon])
            out.append(self._batch(
                obs=self.obs[slots, e], action=self.action[slots, e], reward=returns,
                next_obs=np.repeat(next_obs[e : e + 1], c, axis=0), discount=self.powers[horizon],
                terminated=np.full(c, float(terminated[e])), mu=self.mu[slots, e]))
            self.count[e] = 0
        if not out:
            return None
        return out[0] if len(out) == 1 else TransitionBatch.concat(out)

    def _batch(self, obs, action, reward, next_obs, discount, terminated, mu) -> TransitionBatch:
        return TransitionBatch(
            obs=np.asarray(obs, self.obs_dtype), action=np.asarray(action, np.int64),
            reward=np.asarray(reward, np.float32), next_obs=np.asarray(next_obs, self.obs_dtype),
            discount=np.asarray(discount, np.float32), terminated=np.asarray(terminated, np.float32),
            behaviour_probs=np.asarray(mu, np.float32))
