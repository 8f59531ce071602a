"""Making environments and encoding their observations as flat float32 features (real, categorical, or parts)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from a2cper_dist.nn.features import Features, Part, cardinalities

MAX_FEATURES = 4096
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


SUPPORTED = "Box (up to rank 3), Discrete, MultiDiscrete, MultiBinary, and Dict and Tuple of them"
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
    """Box -> flattened float32 features; Discrete and MultiDiscrete -> categorical features; Dict, Tuple -> parts.

    A ``Discrete(n)`` observation is one categorical feature, a ``MultiDiscrete`` one one per
    component: feature k holds ``offsets[k] + (value - start)``, its row in the network's one
    embedding table (``nn.networks.EmbeddingTokenizer``), as float32. ``dim`` is then a
    ``nn.features.Features`` that carries the cardinalities to the networks.

    A ``Dict`` or ``Tuple`` observation (nested too) is its leaves side by side in one row, in the
    space's key order, each encoded as it would be alone; ``dim`` is a ``Features`` whose ``parts``
    say where each leaf sits, so the attention encoder gives each leaf its own tokens. ``key`` names
    the part this encoder is (for its errors).

    Raises:
        EnvError: a space it cannot take (Text, Graph, Sequence, a Box of rank 4 or more, ...), naming
            the space and its key.
    """

    def __init__(self, space: gym.Space, key: str = "") -> None:
        self.space, self.key = space, key
        self.offsets: np.ndarray | None = None
        self.start: np.ndarray | int = 0
        self.leaves: list[tuple[tuple, ObsEncoder]] = []
        self.dim: int
        cards: tuple[int, ...] = ()
        if isinstance(space, (gym.spaces.Dict, gym.spaces.Tuple)):
            self.kind = "parts"
            self.leaves = [(path, ObsEncoder(sub, name)) for name, path, sub in _leaves(space, key)]
            if not self.leaves:
                raise _refusal(space, key, "has no parts")
            layout: list[Part] = []
            offset = 0
            for _, leaf in self.leaves:
                layout.append(Part(leaf.key, offset, int(leaf.dim), leaf.dim))
                offset += int(leaf.dim)
            self.dim = Features(offset, parts=tuple(layout))
            rows = sum(sum(cardinalities(p.features)) for p in layout)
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
        elif isinstance(space, (gym.spaces.Box, gym.spaces.MultiBinary)):
            rank = len(space.shape)
            if rank > MAX_BOX_RANK:
                raise _refusal(space, key, f"of rank {rank} is not supported (at most {MAX_BOX_RANK})")
            # A uint8 / bool Box of rank 3 is an image: flattened as real features until the image
            # tokenizer (a conv stem) takes it; this is where its own encoding will plug in.
            self.kind, self.dim = "box", int(np.prod(space.shape))
        else:
            raise _refusal(space, key, "is not supported")
        if cards:
            self.offsets = np.cumsum((0, *cards[:-1])).astype(np.int64)
            self.dim = Features(len(cards), cards)
            if sum(cards) > MAX_EMBEDDING_ROWS:
                raise EnvError(f"observation space {space} has {sum(cards)} categorical values in all; supported: "
                               f"up to {MAX_EMBEDDING_ROWS}")
        if not 1 <= self.dim <= MAX_FEATURES:
            where = f"observation key {key!r}: {space}" if key else f"observation space {space}"
            raise EnvError(f"{where} encodes to {self.dim} features; supported: 1..{MAX_FEATURES}")

    def __call__(self, obs: Any) -> np.ndarray:
        """[E, ...] raw observations (for a Dict or Tuple: its structure of [E, ...] arrays) -> [E, dim] float32."""
        if self.leaves:
            return np.concatenate([leaf(_pick(obs, path)) for path, leaf in self.leaves], axis=1)
        obs = np.asarray(obs)
        if self.offsets is not None:
            values = obs.reshape(obs.shape[0], -1).astype(np.int64) - self.start
            return (values + self.offsets).astype(np.float32)
        return obs.reshape(obs.shape[0], -1).astype(np.float32, copy=False)

    def encode_list(self, observations: Sequence[Any]) -> np.ndarray:
        """A list of single observations (as an env returns them one at a time) -> [E, dim] float32."""
        if self.leaves:
            return np.concatenate([leaf(np.stack([_pick(o, path) for o in observations]))
                                   for path, leaf in self.leaves], axis=1)
        return self(np.stack([np.asarray(o) for o in observations]))

    def encode(self, obs: Any) -> tuple[np.ndarray, bool]:
        """One observation or a batch of them -> (features [B, dim] float32, whether it was one observation).

        Raises:
            ValueError: its shape (for a Dict or Tuple: its first part's) is neither the space's nor a batch of it.
        """
        path, leaf = self.leaves[0] if self.leaves else ((), self)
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


def make_env_fn(env_id: str, **kwargs: Any) -> Callable[[], gym.Env]:
    """A constructor of the env; ``kwargs`` go to ``gym.make`` (e.g. ``render_mode="rgb_array"``)."""
    name = resolve_env_id(env_id)
    return lambda: gym.make(name, **kwargs)


class EnvInfo(NamedTuple):
    """What the system needs to know of an env before training on it."""

    env_id: str
    encoder: ObsEncoder
    num_actions: int
    action_start: int
    reward_threshold: float | None
    max_episode_steps: int | None = None
    """The env's time limit (None: no TimeLimit wrapper)."""


def check_env(env_id: str) -> EnvInfo:
    """Builds the env once and checks that it can be trained on."""
    spec = env_spec(env_id)
    try:
        env = gym.make(spec.id)
    except Exception as exc:  # an env's own constructor can raise anything
        raise EnvError(f"cannot create env {spec.id!r}: {exc}") from None
    try:
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise EnvError(f"env {spec.id!r} has action space {env.action_space}; A2CPER needs a Discrete one")
        encoder = ObsEncoder(env.observation_space)
        space = env.action_space
        return EnvInfo(spec.id, encoder, int(space.n), int(space.start), spec.reward_threshold,
                       spec.max_episode_steps)
    finally:
        env.close()


class _ImportingMaker:
    """``make_env_fn`` for a subprocess: imports ``module`` of ``module:EnvId`` there first (it registers the env)."""

    def __init__(self, env_id: str, **kwargs: Any) -> None:
        self.env_id, self.kwargs = env_id, kwargs

    def __call__(self) -> gym.Env:
        return gym.make(resolve_env_id(self.env_id), **self.kwargs)


def make_vector_env(env_id: str, num_envs: int, mode: str = "sync",
                    **kwargs: Any) -> gym.vector.SyncVectorEnv | gym.vector.AsyncVectorEnv:
    """``sync``: the copies step one after another in this process; ``async``: each copy in its own
    subprocess (forkserver: no fork of a threaded Ray worker), stepped together, which pays where the
    env waits (a simulator, a server) rather than computes. Gymnasium >= 1.0 autoresets on the step
    after an episode ends, in both. ``kwargs`` go to ``gym.make``."""
    if mode == "async":
        return gym.vector.AsyncVectorEnv([_ImportingMaker(env_id, **kwargs) for _ in range(num_envs)],
                                         context="forkserver")
    return gym.vector.SyncVectorEnv([make_env_fn(env_id, **kwargs) for _ in range(num_envs)])
