"""Making environments and encoding their observations as flat rows: float32 features (real or categorical), or an
image's uint8 values."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple, cast

import gymnasium as gym
import numpy as np

from a2cper_dist.config import ENV_WRAPPERS, ConfigError, EnvConfig
from a2cper_dist.nn.features import Features, Image

MAX_FEATURES = 4096
MAX_IMAGE_VALUES = 1 << 18
"""Most values (H * W * C) of an image observation (an Atari frame, 210 x 160 x 3, is 100,800)."""
LAYOUTS = ("auto", "hwc", "chw")
MAX_EMBEDDING_ROWS = 1 << 20
"""Most categorical values of one observation in all (rows of the embedding table; float32 holds them exactly)."""


class EnvError(ValueError):
    """An env the system cannot train on; the message says why."""


def resolve_env_id(env_id: str) -> str:
    """Imports ``module`` of ``module:EnvId`` (so it registers the env) and returns ``EnvId``."""
    module, sep, name = env_id.partition(":")
    if not sep:
        return env_id
    try:
        importlib.import_module(module)
    except ImportError as exc:
        raise EnvError(f"cannot import module {module!r} for env {env_id!r}: {exc}") from None
    return name


def env_spec(env_id: str) -> gym.envs.registration.EnvSpec:
    name = resolve_env_id(env_id)
    try:
        return gym.spec(name)
    except gym.error.Error as exc:
        raise EnvError(f"unknown env id {name!r}: {exc}") from None


def image_layout(shape: tuple[int, ...], layout: str = "auto") -> str:
    """``hwc`` or ``chw`` for a rank-3 image shape: ``auto`` takes channels first only when the first axis is
    shorter than the last (``(3, 64, 64)``, ``(4, 84, 84)``); a tie (MinAtar's ``(10, 10, 10)``) is gymnasium's
    channels-last, which ``env.image_layout`` overrides."""
    if layout != "auto":
        return layout
    return "chw" if shape[0] < shape[2] else "hwc"


def is_image(space: gym.Space) -> bool:
    """A ``Box`` of integers or bools within [0, 255] of rank 2 (a grey frame), 3 (an RGB frame, MiniGrid's image,
    MinAtar's grid) or 4 (``FrameStackObservation``'s stack of rank-3 frames)."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) not in (2, 3, 4):
        return False
    if not (np.issubdtype(space.dtype, np.integer) or np.issubdtype(space.dtype, np.bool_)):
        return False
    return bool(np.all(space.low >= 0) and np.all(space.high <= 255))


class ObsEncoder:
    """Box -> flattened float32 features; an image -> its uint8 values; Discrete and MultiDiscrete -> categorical.

    A ``Discrete(n)`` observation is one categorical feature, a ``MultiDiscrete`` one one per
    component: feature k holds ``offsets[k] + (value - start)``, its row in the network's one
    embedding table (``nn.networks.EmbeddingTokenizer``), as float32. ``dim`` is then a
    ``nn.networks.Features`` that carries the cardinalities to the networks. An image
    (``is_image``) stays ``uint8`` in its own layout (``image_layout``), one row of H * W * C values:
    its ``Features.image`` tells the networks its shape and scale (1 / high), and they scale it. A
    grey frame is one channel; a stack of S frames of C channels is one image of S * C channels.
    """

    def __init__(self, space: gym.Space, layout: str = "auto") -> None:
        self.offsets: np.ndarray | None = None
        self.start: np.ndarray | int = 0
        self.fold = False
        self.dim: int
        cards: tuple[int, ...]
        if layout not in LAYOUTS:
            raise EnvError(f"image layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
        if isinstance(space, gym.spaces.Discrete):
            self.kind, self.start = "embed", int(space.start)
            cards = (int(space.n),)
        elif isinstance(space, gym.spaces.MultiDiscrete):
            self.kind = "embed"
            cards = tuple(int(n) for n in np.asarray(space.nvec).reshape(-1))
            self.start = np.asarray(getattr(space, "start", 0), np.int64).reshape(-1)
        elif is_image(space):
            box = cast(gym.spaces.Box, space)
            self.kind, cards = "image", ()
            shape = tuple(int(n) for n in box.shape)
            shape = (*shape, 1) if len(shape) == 2 else shape
            stack = shape[0] if len(shape) == 4 else 1
            frame = shape[-3:]
            order = image_layout(frame, layout)
            h, w, c = frame if order == "hwc" else (frame[1], frame[2], frame[0])
            self.fold = stack > 1 and order == "hwc"  # [S, H, W, C] -> rows of [H, W, S*C] (a uint8 copy)
            c *= stack
            high = float(np.max(box.high))
            self.dim = Features(h * w * c, image=Image(h, w, c, order, 1.0 / high if high > 0 else 1.0))
            if self.dim > MAX_IMAGE_VALUES:
                raise EnvError(f"observation space {space} has {int(self.dim)} values; supported images: up to "
                               f"{MAX_IMAGE_VALUES} (a ResizeObservation wrapper makes it smaller)")
        elif isinstance(space, gym.spaces.Box):
            self.kind, self.dim = "box", int(np.prod(space.shape))
            cards = ()
        else:
            raise EnvError(f"cannot encode observation space {space}: only Box, Discrete and MultiDiscrete are "
                           "supported")
        if cards:
            self.offsets = np.cumsum((0, *cards[:-1])).astype(np.int64)
            self.dim = Features(len(cards), cards)
            if sum(cards) > MAX_EMBEDDING_ROWS:
                raise EnvError(f"observation space {space} has {sum(cards)} categorical values in all; supported: "
                               f"up to {MAX_EMBEDDING_ROWS}")
        if self.kind != "image" and not 1 <= self.dim <= MAX_FEATURES:
            raise EnvError(f"observation space {space} encodes to {self.dim} features; supported: 1..{MAX_FEATURES}")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """[E, ...] raw observations -> [E, dim] float32 (an image: uint8, no copy when it already is)."""
        obs = np.asarray(obs)
        if self.offsets is not None:
            values = obs.reshape(obs.shape[0], -1).astype(np.int64) - self.start
            return (values + self.offsets).astype(np.float32)
        if self.kind == "image":
            if self.fold:  # a stack of channels-last frames: its frames become channels
                obs = np.moveaxis(obs, 1, -2)
            return obs.reshape(obs.shape[0], -1).astype(np.uint8, copy=False)
        return obs.reshape(obs.shape[0], -1).astype(np.float32, copy=False)


def wrap(env: gym.Env, wrappers: Sequence[Mapping[str, Any]]) -> gym.Env:
    """``env`` inside ``env.wrappers`` (the first innermost), each a ``gymnasium.wrappers`` class from ``ENV_WRAPPERS``.

    A list in the kwargs becomes a tuple (YAML has no tuples; ``ResizeObservation(shape=...)`` wants one).

    Raises:
        ConfigError: a name off the list, or kwargs the wrapper refuses (one line naming the wrapper).
    """
    for i, item in enumerate(wrappers):
        name = item["name"]
        if name not in ENV_WRAPPERS:
            raise ConfigError(f"env.wrappers[{i}]: unknown wrapper {name!r} (known: {', '.join(ENV_WRAPPERS)})")
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in (item.get("kwargs") or {}).items()}
        try:
            env = getattr(gym.wrappers, name)(env, **kwargs)
        except Exception as exc:  # a wrapper refuses bad kwargs with anything (TypeError, AssertionError, ...)
            env.close()
            detail = str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__
            raise ConfigError(f"env.wrappers[{i}] {name} with kwargs {dict(kwargs)}: {detail}") from None
    return env


def make_env_fn(env_id: str, env_cfg: EnvConfig | None = None, **kwargs: Any) -> Callable[[], gym.Env]:
    """A constructor of the env inside ``env_cfg.wrappers``; ``kwargs`` go to ``gym.make`` (e.g.
    ``render_mode="rgb_array"``)."""
    name = resolve_env_id(env_id)
    wrappers = env_cfg.wrappers if env_cfg is not None else ()
    return lambda: wrap(gym.make(name, **kwargs), wrappers)


class EnvInfo(NamedTuple):
    """What the system needs to know of an env before training on it."""

    env_id: str
    encoder: ObsEncoder
    num_actions: int
    action_start: int
    reward_threshold: float | None
    max_episode_steps: int | None = None
    """The env's time limit (None: no TimeLimit wrapper)."""
    env_cfg: EnvConfig = EnvConfig()
    """The config's ``env`` section it was checked with (every copy of the env is made the same way)."""


def check_env(env_id: str, env_cfg: EnvConfig | None = None) -> EnvInfo:
    """Builds the env once and checks that it can be trained on (``env_cfg``: the config's ``env`` section)."""
    env_cfg = env_cfg or EnvConfig()
    spec = env_spec(env_id)
    try:
        env = gym.make(spec.id)
    except Exception as exc:  # an env's own constructor can raise anything
        raise EnvError(f"cannot create env {spec.id!r}: {exc}") from None
    env = wrap(env, env_cfg.wrappers)
    try:
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise EnvError(f"env {spec.id!r} has action space {env.action_space}; A2CPER needs a Discrete one")
        encoder = ObsEncoder(env.observation_space, env_cfg.image_layout)
        space = env.action_space
        return EnvInfo(spec.id, encoder, int(space.n), int(space.start), spec.reward_threshold,
                       spec.max_episode_steps, env_cfg)
    finally:
        env.close()


class _ImportingMaker:
    """``make_env_fn`` for a subprocess: imports ``module`` of ``module:EnvId`` there first (it registers the env)."""

    def __init__(self, env_id: str, env_cfg: EnvConfig | None = None, **kwargs: Any) -> None:
        self.env_id, self.env_cfg, self.kwargs = env_id, env_cfg, kwargs

    def __call__(self) -> gym.Env:
        return make_env_fn(self.env_id, self.env_cfg, **self.kwargs)()


def make_vector_env(env_id: str, num_envs: int, mode: str = "sync", env_cfg: EnvConfig | None = None,
                    **kwargs: Any) -> gym.vector.SyncVectorEnv | gym.vector.AsyncVectorEnv:
    """``sync``: the copies step one after another in this process; ``async``: each copy in its own
    subprocess (forkserver: no fork of a threaded Ray worker), stepped together, which pays where the
    env waits (a simulator, a server) rather than computes. Gymnasium >= 1.0 autoresets on the step
    after an episode ends, in both. Each copy is inside ``env_cfg.wrappers``; ``kwargs`` go to ``gym.make``."""
    if mode == "async":
        return gym.vector.AsyncVectorEnv([_ImportingMaker(env_id, env_cfg, **kwargs) for _ in range(num_envs)],
                                         context="forkserver")
    return gym.vector.SyncVectorEnv([make_env_fn(env_id, env_cfg, **kwargs) for _ in range(num_envs)])
