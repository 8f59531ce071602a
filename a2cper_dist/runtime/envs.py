"""Making environments and encoding their observations as flat float32 features."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

MAX_FEATURES = 4096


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


class ObsEncoder:
    """Box -> flattened float32; Discrete(n) -> one-hot of width n."""

    def __init__(self, space: gym.Space) -> None:
        if isinstance(space, gym.spaces.Discrete):
            self.kind, self.n, self.start = "onehot", int(space.n), int(space.start)
            self.dim = self.n
        elif isinstance(space, gym.spaces.Box):
            self.kind, self.dim = "box", int(np.prod(space.shape))
        else:
            raise EnvError(f"cannot encode observation space {space}: only Box and Discrete are supported")
        if not 1 <= self.dim <= MAX_FEATURES:
            raise EnvError(f"observation space {space} encodes to {self.dim} features; supported: 1..{MAX_FEATURES}")

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """[E, ...] raw observations -> [E, dim] float32."""
        obs = np.asarray(obs)
        if self.kind == "onehot":
            out = np.zeros((obs.shape[0], self.n), np.float32)
            out[np.arange(obs.shape[0]), obs.astype(np.int64) - self.start] = 1.0
            return out
        return obs.reshape(obs.shape[0], -1).astype(np.float32, copy=False)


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
