"""Synthetic envs for the tests. Importing this module registers them (``--env tests.synthetic_envs:XorOfEight-v0``).

``WideSparse-v0``: 64 features of which 2 decide the rewarded action (see ``WideSparse``).

``CueAndSign-v0``: a Dict observation (a Box part and a Discrete part) whose right action only their
combination says (see ``CueAndSign``).

``MarkedCell-v0``: a 10x10 two-channel uint8 image; the rewarded action is its domino's orientation (``MarkedCell``).

``XorOfEight-v0``: each step shows 8 independent uniform features in [-1, 1]; the rewarded
action is 1 when features 2 and 5 have the same sign, else 0 (reward 1 when right, episodes
of 20 steps). Only features 2 and 5 matter, and only together (a sum of per-feature terms
cannot decide it), so a trained actor's attention should land on them. It has no rendering.
"""

import gymnasium as gym
import numpy as np

RELEVANT = (2, 5)
NUM_FEATURES = 8


class _RandomFeatures(gym.Env):
    """Each step draws ``width`` independent uniform features in [-1, 1]; reward 1 when the action is
    ``rule(x[a], x[b])`` for the two ``relevant`` features, else 0; episodes of ``length`` steps."""

    metadata = {"render_modes": []}
    action_space = gym.spaces.Discrete(2)
    width: int
    relevant: tuple[int, int]

    def __init__(self, length: int = 20) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (self.width,), np.float32)
        self.length = length
        self.t = 0
        self.obs = np.zeros(self.width, np.float32)

    @staticmethod
    def rule(x: float, y: float) -> bool:
        raise NotImplementedError

    def _draw(self) -> np.ndarray:
        self.obs = self.np_random.uniform(-1.0, 1.0, self.width).astype(np.float32)
        return self.obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action):
        a, b = self.relevant
        reward = float(int(action) == int(self.rule(self.obs[a], self.obs[b])))
        self.t += 1
        return self._draw(), reward, self.t >= self.length, False, {}


class XorOfEight(_RandomFeatures):
    """8 features, 2 of which decide the rewarded action through the sign of their product."""

    width, relevant = NUM_FEATURES, RELEVANT

    @staticmethod
    def rule(x: float, y: float) -> bool:
        return x * y > 0


gym.register("XorOfEight-v0", entry_point=XorOfEight, reward_threshold=19.0)


WIDE_FEATURES = 64
WIDE_RELEVANT = (10, 41)


class WideSparse(_RandomFeatures):
    """64 features, 2 of which decide the rewarded action: 1 when ``x[10] + x[41] > 0``, else 0.

    The two features sit in different groups of neighbouring features (at the default
    ``network.max_tokens`` of 8, groups of 8), so the encoder must weigh two of its tokens
    against the other 6 and ignore 62 features of noise. Reward 1 when right, episodes of 20 steps.
    """

    width, relevant = WIDE_FEATURES, WIDE_RELEVANT

    @staticmethod
    def rule(x: float, y: float) -> bool:
        return x + y > 0


gym.register("WideSparse-v0", entry_point=WideSparse, reward_threshold=19.0)


CUE_FEATURES = 4


class CueAndSign(gym.Env):
    """A Dict observation: ``x``, 4 uniform features in [-1, 1], and ``cue``, a fair coin (Discrete(2)). The rewarded
    action is 1 when ``x[0] > 0`` equals ``cue == 1``, else 0 (reward 1 when right, episodes of 20 steps), so
    neither part alone says it (each alone: 10 of 20, as random acting), and no sum of a term per part does either:
    the encoder must weigh the two parts together. It has no rendering."""

    metadata = {"render_modes": []}
    action_space = gym.spaces.Discrete(2)
    observation_space = gym.spaces.Dict({"cue": gym.spaces.Discrete(2),
                                         "x": gym.spaces.Box(-1.0, 1.0, (CUE_FEATURES,), np.float32)})

    def __init__(self, length: int = 20) -> None:
        self.length = length
        self.t = 0
        self.obs: dict = {}

    @staticmethod
    def right_action(obs: dict) -> int:
        return int((obs["x"][0] > 0) == (int(obs["cue"]) == 1))

    def _draw(self) -> dict:
        self.obs = {"cue": int(self.np_random.integers(2)),
                    "x": self.np_random.uniform(-1.0, 1.0, CUE_FEATURES).astype(np.float32)}
        return self.obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action):
        reward = float(int(action) == self.right_action(self.obs))
        self.t += 1
        return self._draw(), reward, self.t >= self.length, False, {}


gym.register("CueAndSign-v0", entry_point=CueAndSign, reward_threshold=19.0)


GRID = 10
"""``MarkedCell-v0``'s grid side."""


class MarkedCell(gym.Env):
    """A 10x10 image (uint8, two channels, 0 or 255): channel 0 holds one domino, two neighbouring lit cells
    anywhere on the grid, lying (action 0) or standing (action 1); channel 1 holds 12 lit cells of noise. Reward 1
    when the action is the domino's orientation, episodes of 20 steps, a fresh image each step.

    What the lit cells form, wherever they are, decides the action: no single value, nor any sum of values, tells
    it (a lying and a standing domino light as many cells, in every region alike); a 3x3 convolution sees it in
    one cell.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}
    action_space = gym.spaces.Discrete(2)
    observation_space = gym.spaces.Box(0, 255, (GRID, GRID, 2), np.uint8)

    def __init__(self, length: int = 20, render_mode: str | None = None) -> None:
        self.length, self.render_mode = length, render_mode
        self.t = 0
        self.standing = False
        self.cell = (0, 0)
        self.obs = np.zeros((GRID, GRID, 2), np.uint8)

    def _draw(self) -> np.ndarray:
        self.obs = np.zeros((GRID, GRID, 2), np.uint8)
        self.standing = bool(self.np_random.integers(0, 2))
        dr, dc = (1, 0) if self.standing else (0, 1)
        r, c = int(self.np_random.integers(0, GRID - dr)), int(self.np_random.integers(0, GRID - dc))
        self.cell = (r, c)
        self.obs[[r, r + dr], [c, c + dc], 0] = 255
        noise = self.np_random.choice(GRID * GRID, 12, replace=False)
        self.obs[noise // GRID, noise % GRID, 1] = 255
        return self.obs.copy()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._draw(), {}

    def step(self, action):
        reward = float(int(action) == int(self.standing))
        self.t += 1
        return self._draw(), reward, self.t >= self.length, False, {}

    def render(self):
        """The frame as RGB: the domino red, the noise green, 8 pixels a cell."""
        rgb = np.zeros((GRID, GRID, 3), np.uint8)
        rgb[..., 0], rgb[..., 1] = self.obs[..., 0], self.obs[..., 1] // 2
        return np.kron(rgb, np.ones((8, 8, 1), np.uint8))


gym.register("MarkedCell-v0", entry_point=MarkedCell, reward_threshold=19.0)


class MarkedCellAndCue(MarkedCell):
    """A Dict of ``MarkedCell``'s image (``frame``) and a fair coin (``cue``, Discrete(2)): the rewarded action is
    the domino's orientation (1 standing) when the cue is 0, the other one when it is 1. Neither part alone says it
    (each alone: 10 of 20), so the encoder must read the frame's shape through its stem and weigh it with the cue."""

    observation_space = gym.spaces.Dict({"cue": gym.spaces.Discrete(2),
                                         "frame": gym.spaces.Box(0, 255, (GRID, GRID, 2), np.uint8)})

    def __init__(self, length: int = 20, render_mode: str | None = None) -> None:
        super().__init__(length, render_mode)
        self.cue = 0

    def _draw(self) -> dict:  # type: ignore[override]
        frame = super()._draw()
        self.cue = int(self.np_random.integers(2))
        return {"cue": self.cue, "frame": frame}

    def step(self, action):
        reward = float(int(action) == int(self.standing) ^ self.cue)
        self.t += 1
        return self._draw(), reward, self.t >= self.length, False, {}


gym.register("MarkedCellAndCue-v0", entry_point=MarkedCellAndCue, reward_threshold=19.0)


class MarkedCellAndSign(MarkedCell):
    """A Dict of ``MarkedCell``'s image (``frame``) and a real-valued cue (``sign``, a Box of one float in [-1, 1],
    at -1 or 1): the rewarded action is the domino's orientation when the sign is positive,
    the other one when it is negative. The row is float32 (the cue is real), so the replay keeps the frame's
    columns as uint8 beside the cue's float bytes (``replay/rows.PackedRows``)."""

    observation_space = gym.spaces.Dict({"frame": gym.spaces.Box(0, 255, (GRID, GRID, 2), np.uint8),
                                         "sign": gym.spaces.Box(-1.0, 1.0, (1,), np.float32)})

    def __init__(self, length: int = 20, render_mode: str | None = None) -> None:
        super().__init__(length, render_mode)
        self.flip = False

    def _draw(self) -> dict:  # type: ignore[override]
        frame = super()._draw()
        self.flip = bool(self.np_random.integers(2))
        return {"frame": frame, "sign": np.array([-1.0 if self.flip else 1.0], np.float32)}

    def step(self, action):
        reward = float(int(action) == int(self.standing) ^ self.flip)
        self.t += 1
        return self._draw(), reward, self.t >= self.length, False, {}


gym.register("MarkedCellAndSign-v0", entry_point=MarkedCellAndSign, reward_threshold=19.0)
