"""Making environments and encoding their observations as flat rows: float32 features (real, categorical, or the
parts of a Dict or Tuple), or an image's uint8 values."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple, cast

import gymnasium as gym
import numpy as np

from a2cper_dist.config import ENV_WRAPPERS, ConfigError, EnvConfig
from a2cper_dist.nn.features import Features, Image, Part, cardinalities, image_of, obs_dtype
from a2cper_dist.nn.features import parts as parts_of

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


SUPPORTED = ("Box (up to rank 3; an image of integers in [0, 255] up to rank 4), Discrete, MultiDiscrete, MultiBinary, "
             "and Dict and Tuple of them")
MAX_BOX_RANK = 3


def _leaves(space: gym.Space, key: str = "", path: tuple = ()) -> list[tuple[str, tuple, gym.Space]]:
    """(key, path, space) of each leaf of a nested Dict / Tuple space, in the space's own key order."""
    if isinstance(space, gym.spaces.Dict):
        return [leaf for name, sub in space.spaces.items()
                for leaf in _leaves(sub, f"{key}.{name}" if key else str(name), (*path, name))]
    if isinstance(space, gym.spaces.Tuple):
        return [leaf for i, sub in enumerate(space.spaces) for leaf in _leaves(sub, f"{key}[{i}]", (*path, i))]
    return [(key, path, space)]


def _pick(obs: Any, path: tuple) -> Any:
    for step in path:
        obs = obs[step]
    return obs


def _refusal(space: gym.Space, key: str, why: str) -> EnvError:
    """The one-line error for a space the encoder cannot take, naming the key of a Dict or Tuple part."""
    if not key:
        return EnvError(f"observation space {space} {why}; supported: {SUPPORTED}")
    hint = "drop it with env wrapper FilterObservation" if not key.startswith("[") else \
        "drop it with an observation wrapper"
    return EnvError(f"observation key {key!r}: {space} {why}; {hint}")


class ObsEncoder:
    """Box -> flattened float32 features; an image -> its uint8 values; Discrete and MultiDiscrete -> categorical
    features; Dict, Tuple -> parts.

    A ``Discrete(n)`` observation is one categorical feature, a ``MultiDiscrete`` one one per
    component: feature k holds ``offsets[k] + (value - start)``, its row in the network's one
    embedding table (``nn.networks.EmbeddingTokenizer``), as float32. ``dim`` is then a
    ``nn.features.Features`` that carries the cardinalities to the networks.

    An image (``is_image``) stays ``uint8`` in its own layout (``image_layout``), one row of
    H * W * C values: its ``Features.image`` tells the networks its shape and scale (1 / ``image_high``, else
    1 / the Box's high), and they scale it. A grey frame is one channel; a stack of S frames of C channels is one
    image of S * C channels.

    A ``Dict`` or ``Tuple`` observation (nested too) is its leaves side by side in one row, in the
    space's key order, each encoded as it would be alone (an image part gets its own convolutional stem in
    the networks). The row is ``uint8`` when every value fits (an image part beside other images or small
    categorical parts: ``features.obs_dtype``), else float32; ``dim`` is a ``Features`` whose ``parts`` say
    where each leaf sits, so the attention encoder gives each leaf its own tokens. ``key`` names the part
    this encoder is (for its errors). A Dict of one part
    (``FilterObservation`` keeping one key) is that part alone.

    Raises:
        EnvError: a space it cannot take (Text, Graph, Sequence, a Box of rank 4 or more that is no
            image, ...), naming the space and its key.
    """

    def __init__(self, space: gym.Space, layout: str = "auto", key: str = "", image_high: float = 0.0) -> None:
        self.space, self.key = space, key
        self.path: tuple = ()
        """Where the observation sits in what the env returns: a one-part Dict's key, else ()."""
        self.offsets: np.ndarray | None = None
        self.start: np.ndarray | int = 0
        self.fold = False
        self.leaves: list[tuple[tuple, ObsEncoder]] = []
        self.dim: int
        cards: tuple[int, ...] = ()
        if layout not in LAYOUTS:
            raise EnvError(f"image layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
        if isinstance(space, (gym.spaces.Dict, gym.spaces.Tuple)):
            self.kind = "parts"
            leaves = _leaves(space, key)
            if len(leaves) == 1 and not key:  # one part (FilterObservation kept one key) is the observation
                ((name, path, sub),) = leaves
                self.__init__(sub, layout, name, image_high=image_high)  # type: ignore[misc]  # as that space alone
                self.path = path
                return
            self.leaves = [(path, ObsEncoder(sub, layout, name, image_high=image_high))
                           for name, path, sub in leaves]
            if not self.leaves:
                raise _refusal(space, key, "has no parts")
            parts: list[Part] = []
            offset = 0
            for _, leaf in self.leaves:
                parts.append(Part(leaf.key, offset, int(leaf.dim), leaf.dim))
                offset += int(leaf.dim)
            self.dim = Features(offset, parts=tuple(parts))
            rows = sum(sum(cardinalities(p.features)) for p in parts)
            if rows > MAX_EMBEDDING_ROWS:
                raise EnvError(f"observation space {space} has {rows} categorical values in all; supported: up to "
                               f"{MAX_EMBEDDING_ROWS}")
        elif isinstance(space, gym.spaces.Discrete):
            self.kind, self.start = "embed", int(space.start)
            cards = (int(space.n),)
        elif isinstance(space, gym.spaces.MultiDiscrete):
            self.kind = "embed"
            cards = tuple(int(n) for n in np.asarray(space.nvec).reshape(-1))
            self.start = np.asarray(getattr(space, "start", 0), np.int64).reshape(-1)
        elif is_image(space):
            box = cast(gym.spaces.Box, space)
            self.kind = "image"
            shape = tuple(int(n) for n in box.shape)
            shape = (*shape, 1) if len(shape) == 2 else shape
            stack = shape[0] if len(shape) == 4 else 1
            frame = shape[-3:]
            order = image_layout(frame, layout)
            h, w, c = frame if order == "hwc" else (frame[1], frame[2], frame[0])
            self.fold = stack > 1 and order == "hwc"  # [S, H, W, C] -> rows of [H, W, S*C] (a uint8 copy)
            c *= stack
            high = image_high or float(np.max(box.high))
            self.dim = Features(h * w * c, image=Image(h, w, c, order, 1.0 / high if high > 0 else 1.0))
            if self.dim > MAX_IMAGE_VALUES:
                where = f"observation key {key!r}: {space}" if key else f"observation space {space}"
                raise EnvError(f"{where} has {int(self.dim)} values; supported images: up to {MAX_IMAGE_VALUES} "
                               "(a ResizeObservation wrapper makes it smaller)")
        elif isinstance(space, (gym.spaces.Box, gym.spaces.MultiBinary)):
            rank = len(space.shape)
            if rank > MAX_BOX_RANK:
                raise _refusal(space, key, f"of rank {rank} is not supported (at most {MAX_BOX_RANK}, or an image of "
                               "integers in [0, 255])")
            self.kind, self.dim = "box", int(np.prod(space.shape))
        else:
            raise _refusal(space, key, "is not supported")
        if cards:
            self.offsets = np.cumsum((0, *cards[:-1])).astype(np.int64)
            self.dim = Features(len(cards), cards)
            if sum(cards) > MAX_EMBEDDING_ROWS:
                raise EnvError(f"observation space {space} has {sum(cards)} categorical values in all; supported: "
                               f"up to {MAX_EMBEDDING_ROWS}")
        images = sum(p.width for p in parts_of(self.dim) if image_of(p.features) is not None)  # capped alone
        if self.kind != "image" and not (1 <= self.dim and self.dim - images <= MAX_FEATURES):
            where = f"observation key {key!r}: {space}" if key else f"observation space {space}"
            raise EnvError(f"{where} encodes to {self.dim} features; supported: 1..{MAX_FEATURES}")
        self.dtype: type = obs_dtype(self.dim)
        """The rows' dtype (``features.obs_dtype``)."""

    def __call__(self, obs: Any) -> np.ndarray:
        """[E, ...] raw observations (for a Dict or Tuple: its structure of [E, ...] arrays) -> [E, dim] rows of
        ``dtype``: float32, or uint8 for an image (no copy when it already is) and a Dict whose values all fit."""
        if self.leaves:
            return np.concatenate([leaf(_pick(obs, path)).astype(self.dtype, copy=False)
                                   for path, leaf in self.leaves], axis=1)
        return self._rows(np.asarray(_pick(obs, self.path)))

    def _rows(self, obs: np.ndarray) -> np.ndarray:
        """[E, ...] values of one space -> [E, dim] rows."""
        if self.offsets is not None:
            values = obs.reshape(obs.shape[0], -1).astype(np.int64) - self.start
            return (values + self.offsets).astype(np.float32)
        if self.kind == "image":
            if self.fold:  # a stack of channels-last frames: its frames become channels
                obs = np.moveaxis(obs, 1, -2)
            return obs.reshape(obs.shape[0], -1).astype(np.uint8, copy=False)
        return obs.reshape(obs.shape[0], -1).astype(np.float32, copy=False)

    def encode_list(self, observations: Sequence[Any]) -> np.ndarray:
        """A list of single observations (as an env returns them one at a time) -> [E, dim] rows."""
        if self.leaves:
            return np.concatenate([leaf(np.stack([_pick(o, path) for o in observations])).astype(self.dtype,
                                                                                                 copy=False)
                                   for path, leaf in self.leaves], axis=1)
        return self._rows(np.stack([np.asarray(_pick(o, self.path)) for o in observations]))

    def encode(self, obs: Any) -> tuple[np.ndarray, bool]:
        """One observation or a batch of them -> (rows [B, dim], whether it was one observation).

        Raises:
            ValueError: its shape (for a Dict or Tuple: its first part's) is neither the space's nor a batch of it.
        """
        path, leaf = self.leaves[0] if self.leaves else (self.path, self)
        try:
            a = np.asarray(_pick(obs, path))
        except (KeyError, IndexError, TypeError):
            raise ValueError(f"observation {type(obs).__name__} has no part {leaf.key!r}") from None
        shape = tuple(leaf.space.shape or ())
        if a.shape == shape:
            return self.encode_list([obs]), True
        if a.ndim == len(shape) + 1 and a.shape[1:] == shape:
            return self(obs), False
        part = f" (part {leaf.key!r})" if leaf.key else ""
        raise ValueError(f"observation of shape {a.shape}{part}: the observations have shape {shape} "
                         f"(or [batch, *{shape}] for a batch)")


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
        encoder = ObsEncoder(env.observation_space, env_cfg.image_layout, image_high=env_cfg.image_high)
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
