"""Synthetic envs for the tests. Importing this module registers them (``--env tests.synthetic_envs:XorOfEight-v0``).

``WideSparse-v0``: 64 features of which 2 decide the rewarded action (see ``WideSparse``).

``XorOfEight-v0``: each step shows 8 independent uniform features in [-1, 1]; the rewarded
action is 1 when features 2 and 5 have the same sign, else 0 (reward 1 when right, episodes
of 20 steps). Only features 2 and 5 matter, and only together (a sum of per-feature terms
cannot decide it), so a trained actor's attention should land on them. It has no rendering.
"""

import gymnasium as gym
import numpy as np

RELEVANT = (2, 5)
NUM_FEATURES = 8


class XorOfEight(gym.Env):
    """8 features, 2 of which decide the rewarded action through the sign of their product."""

    metadata = {"render_modes": []}
    observation_space = gym.spaces.Box(-1.0, 1.0, (NUM_FEATURES,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, length: int = 20) -> None:
        self.length = length
        self.t = 0
        self.obs = np.zeros(NUM_FEATURES, np.float32)

    def _draw(self) -> np.ndarray:
        self.obs = self.np_random.uniform(-1.0, 1.0, NUM_FEATURES).astype(np.float32)
        return self.obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action):
        a, b = RELEVANT
        reward = float(int(action) == int(self.obs[a] * self.obs[b] > 0))
        self.t += 1
        return self._draw(), reward, self.t >= self.length, False, {}


gym.register("XorOfEight-v0", entry_point=XorOfEight, reward_threshold=19.0)


WIDE_FEATURES = 64
WIDE_RELEVANT = (10, 41)


class WideSparse(gym.Env):
    """64 features, 2 of which decide the rewarded action: 1 when ``x[10] + x[41] > 0``, else 0.

    The two features sit in different groups of neighbouring features (at the default
    ``network.max_tokens`` of 8, groups of 8), so the encoder must weigh two of its tokens
    against the other 6 and ignore 62 features of noise. Reward 1 when right, episodes of 20 steps.
    """

    metadata = {"render_modes": []}
    observation_space = gym.spaces.Box(-1.0, 1.0, (WIDE_FEATURES,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, length: int = 20) -> None:
        self.length = length
        self.t = 0
        self.obs = np.zeros(WIDE_FEATURES, np.float32)

    def _draw(self) -> np.ndarray:
        self.obs = self.np_random.uniform(-1.0, 1.0, WIDE_FEATURES).astype(np.float32)
        return self.obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action):
        a, b = WIDE_RELEVANT
        reward = float(int(action) == int(self.obs[a] + self.obs[b] > 0))
        self.t += 1
        return self._draw(), reward, self.t >= self.length, False, {}


gym.register("WideSparse-v0", entry_point=WideSparse, reward_threshold=19.0)
