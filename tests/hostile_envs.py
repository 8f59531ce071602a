"""Hostile envs for the tests: CartPole whose data turns NaN or infinite, one that raises, and an unencodable space.

Importing this module registers them (``--env tests.hostile_envs:NaNCartPole-v0``).
"""

import os
from pathlib import Path

import gymnasium as gym
import numpy as np


class NonFinite(gym.Wrapper):
    """Every ``every``-th step returns a NaN observation, and the step after it an infinite reward."""

    def __init__(self, env: gym.Env, every: int = 1) -> None:
        super().__init__(env)
        self.every, self.t = every, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        if self.t % self.every == 0:
            obs = np.full_like(obs, np.nan)
        elif self.every > 1 and self.t % self.every == 1:
            reward = float("inf")
        return obs, reward, terminated, truncated, info


gym.register("NaNCartPole-v0", entry_point=lambda: NonFinite(gym.make("CartPole-v1"), every=7))
gym.register("AlwaysNaNCartPole-v0", entry_point=lambda: NonFinite(gym.make("CartPole-v1"), every=1))


class TextInDict(gym.Env):
    """An env with a Dict observation one of whose keys (a Text) the encoder cannot turn into features."""

    observation_space = gym.spaces.Dict({"a": gym.spaces.Discrete(3), "mission": gym.spaces.Text(8)})
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return {"a": 0, "mission": "go"}, {}

    def step(self, action):
        return {"a": 0, "mission": "go"}, 0.0, True, False, {}


gym.register("TextInDict-v0", entry_point=TextInDict)


class Crashing(gym.Wrapper):
    """Raises ``RuntimeError("sensor unplugged")`` at its ``after``-th step, as set by A2CPER_TEST_CRASH.

    ``always:N``: every env, every incarnation. ``once:DIR:N``: only the first env (of any process)
    that creates ``DIR/crashed``. Read from the environment because Ray's worker processes inherit
    the launching process's environment, and nothing else of the test's.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        mode, *rest = os.environ.get("A2CPER_TEST_CRASH", "never:0").split(":")
        self.mode, self.after = mode, int(rest[-1])
        self.marker = Path(rest[0]) / "crashed" if mode == "once" else None
        self.t = 0

    def step(self, action):
        self.t += 1
        if self.t == self.after and self._armed():
            raise RuntimeError("sensor unplugged")
        return self.env.step(action)

    def _armed(self) -> bool:
        if self.mode == "always":
            return True
        if self.marker is None:
            return False
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return False
        return True


gym.register("CrashingCartPole-v0", entry_point=lambda: Crashing(gym.make("CartPole-v1")))


class Endless(gym.Env):
    """Never terminates and has no time limit (registered without ``max_episode_steps``): a policy that
    never fails. Reward 1 per step, observations from a slow rotation (finite, bounded)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = int(self.np_random.integers(0, 100))
        return self._obs(), {}

    def step(self, action):
        self.t += 1 + int(action)
        return self._obs(), 1.0, False, False, {}

    def _obs(self):
        a = self.t / 50.0
        return np.array([np.sin(a), np.cos(a), np.sin(2 * a), np.cos(2 * a)], np.float32)


gym.register("Endless-v0", entry_point=Endless)
