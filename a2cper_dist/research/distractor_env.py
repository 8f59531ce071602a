"""A wide benchmark env of which only a few features matter: CartPole's 4 among 60 of noise.

Issue 19's goal for wide vectors: an env with 64 features, only a few of which carry the state,
trains at no less than half the updates/s of a 4-feature env and is solved within 20k env steps.
``DistractorCartPole-v1`` is CartPole-v1 (its dynamics, rewards, terminations, 500-step limit and
threshold of 475) whose observation is ``features`` floats: CartPole's cart position, cart
velocity, pole angle and pole angular velocity at ``STATE_POSITIONS`` (evenly spread, so that each
lies in its own group of neighbouring features when the attention groups them into tokens), and
at every other position a fresh draw of N(0, ``noise_scale``^2) each step, from the env's own
``np_random`` (so a seeded reset decides the noise too). Train on it with
``--env a2cper_dist.research.distractor_env:DistractorCartPole-v1`` (its config is
``configs/distractorcartpole.yaml``); importing this module registers the id, and it lives in the
package so that every Ray worker imports it from the installed package.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

ENV_ID = "DistractorCartPole-v1"
"""The registered id (``module:EnvId`` form: ``a2cper_dist.research.distractor_env:DistractorCartPole-v1``)."""
FEATURES = 64
"""The observation's width by default: CartPole's 4 state features and 60 of noise."""
STATE_FEATURES = 4


def state_positions(features: int) -> tuple[int, ...]:
    """Where CartPole's 4 state features lie in an observation of ``features``: ``i * features // 4``.

    At 64 features they are 0, 16, 32 and 48: with the attention's default of 8 tokens (groups of
    8 neighbouring features) the state lies in tokens 0, 2, 4 and 6, one feature in each, and
    tokens 1, 3, 5 and 7 are noise only.
    """
    if features < STATE_FEATURES:
        raise ValueError(f"features must be >= {STATE_FEATURES} (CartPole's state), got {features}")
    return tuple(i * features // STATE_FEATURES for i in range(STATE_FEATURES))


class DistractorCartPole(CartPoleEnv):
    """CartPole-v1 observed through ``features`` floats, ``features - 4`` of them Gaussian noise."""

    def __init__(self, features: int = FEATURES, noise_scale: float = 1.0, **kwargs: Any) -> None:
        features = int(features)
        if not noise_scale >= 0:
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale}")
        self.positions = np.asarray(state_positions(features))
        super().__init__(**kwargs)
        self.features = features
        self.noise_scale = float(noise_scale)
        state = self.observation_space
        assert isinstance(state, gym.spaces.Box)  # CartPole's own Box of 4
        low = np.full(features, -np.inf, dtype=np.float32)
        high = np.full(features, np.inf, dtype=np.float32)
        low[self.positions], high[self.positions] = state.low, state.high
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)

    def _widen(self, state: np.ndarray) -> np.ndarray:
        obs = (self.np_random.standard_normal(self.features) * self.noise_scale).astype(np.float32)
        obs[self.positions] = state
        return obs

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        state, info = super().reset(seed=seed, options=options)
        return self._widen(state), info

    def step(self, action: Any) -> tuple:
        state, reward, terminated, truncated, info = super().step(action)
        return self._widen(state), reward, terminated, truncated, info


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=DistractorCartPole, max_episode_steps=500, reward_threshold=475.0,
                 kwargs={"features": FEATURES})
