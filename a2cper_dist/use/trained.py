"""A trained agent: finding its checkpoint, loading its acting network, and acting with it. No Ray.

A run directory holds two kinds of checkpoint (``checkpoint.py``): the rolling
``checkpoints/ckpt-<env_steps>/`` (the whole learner, replay and driver state) and
``checkpoints/best/acting.pt`` (the acting network alone, at the highest greedy evaluation
so far). Both are read with ``torch.load(weights_only=True)``; either gives a ``Policy``.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch
import yaml

from a2cper_dist import algos
from a2cper_dist import config as config_mod
from a2cper_dist.config import Config, ConfigError
from a2cper_dist.nn.policy import ActingPolicy
from a2cper_dist.persist.checkpoint import (
    ACTING_FILE,
    BEST,
    MANIFEST,
    CheckpointError,
    _read_checked,
    latest_checkpoint,
    load_learner,
    read_acting,
)
from a2cper_dist.runtime.envs import EnvInfo, check_env, make_env_fn
from a2cper_dist.use import attention_map

CHECKPOINTS = ("latest", "best")
"""What ``--checkpoint`` names besides a path: the newest rolling checkpoint, or the best one."""


class Loaded(NamedTuple):
    """An acting network restored from a checkpoint, with the config and env it was trained with."""

    network: torch.nn.Module
    cfg: Config
    info: EnvInfo
    source: Path
    """The checkpoint it came from (a ``ckpt-*`` directory or an ``acting.pt``)."""
    meta: dict[str, Any]
    """env_id, algo, env_steps, and for ``best`` its evaluation (eval_return_mean, ...)."""


def _config_from(doc: Any, origin: str) -> Config:
    if not isinstance(doc, dict):
        raise CheckpointError(f"{origin}: no config in it")
    sections = {k: v for k, v in doc.items() if k in config_mod.SECTIONS}
    try:
        cfg = config_mod.merge(Config(), sections, origin)
        config_mod.validate(cfg)
    except ConfigError as exc:
        raise CheckpointError(f"{origin}: {exc}") from None
    return cfg


def run_config(run_dir: Path) -> Config:
    """The resolved config a run saved in ``run_dir/config.yaml``."""
    path = run_dir / "config.yaml"
    if not path.is_file():
        raise CheckpointError(f"{run_dir}: no config.yaml there; is it a run directory?")
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise CheckpointError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    return _config_from(doc, str(path))


def locate(path: str | Path, which: str = "latest") -> Path:
    """The checkpoint that ``path`` names: itself, or in a run directory the ``latest`` or ``best`` one.

    Returns:
        A ``ckpt-*`` directory, or an ``acting.pt`` file.

    Raises:
        CheckpointError: nothing there, or a run directory without such a checkpoint.
    """
    p = Path(path)
    if which not in CHECKPOINTS:
        raise CheckpointError(f"checkpoint {which!r}: expected one of {', '.join(CHECKPOINTS)} or a path")
    if not p.exists():
        raise CheckpointError(f"{p}: no such file or directory")
    if p.is_file():
        return p.parent if p.name in ("learner.pt", MANIFEST) else p
    if (p / ACTING_FILE).is_file():
        return p / ACTING_FILE
    if (p / MANIFEST).is_file():
        return p
    root = p if p.name == "checkpoints" else p / "checkpoints"
    if not root.is_dir():
        what = "run directory" if (p / "config.yaml").is_file() else "directory"
        raise CheckpointError(f"{p}: no checkpoints in this {what} (runs with checkpoint.every_seconds=0 write none)")
    if which == "best":
        best = root / BEST / ACTING_FILE
        if not best.is_file():
            raise CheckpointError(f"{root}: no best checkpoint (written at a run's first evaluation, checkpoints on)")
        return best
    return latest_checkpoint(root, Config().checkpoint.max_bytes).path


def _acting_from_learner(cfg: Config, info: EnvInfo, learner_bytes: bytes, source: Path) -> torch.nn.Module:
    """Decodes a learner checkpoint on the CPU (as ``--resume`` checks it) and returns its acting network."""
    from a2cper_dist.runtime.learner import Learner

    on_cpu = dataclasses.replace(cfg, learner=dataclasses.replace(cfg.learner, device="cpu"))
    rng, threads = torch.get_rng_state(), torch.get_num_threads()
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of a file it then refuses
            warnings.simplefilter("ignore")
            learner = Learner(on_cpu, info.encoder.dim, info.num_actions)
            load_learner(learner, learner_bytes, source=str(source / "learner.pt"))
    finally:
        torch.set_rng_state(rng)
        torch.set_num_threads(threads)
    return learner.algo.acting


def load(path: str | Path, which: str = "latest", expect: Config | None = None) -> Loaded:
    """Loads the acting network of a run directory (``which``: latest or best) or of a checkpoint path.

    Args:
        path: a run directory, its ``checkpoints/``, a ``ckpt-*`` directory, a ``best`` directory or an ``acting.pt``.
        which: for a run directory, ``latest`` or ``best``.
        expect: the config of the run it must belong to: another env or algorithm is refused.

    Raises:
        CheckpointError: no checkpoint, a damaged one, or one that does not fit (env, algorithm, networks).
        EnvError: the env it was trained on cannot be made here.
    """
    source = locate(path, which)
    if source.is_file():
        acting = read_acting(source)
        meta = dict(acting.meta)
        cfg = _config_from(meta.get("config"), str(source))
    else:
        cfg = run_config(source.parent.parent)
        learner_bytes, _, driver = _read_checked(source, cfg.checkpoint.max_bytes)
        meta = {"env_id": cfg.run.env_id, "algo": cfg.run.algo, "env_steps": driver.get("env_steps")}
    if expect is not None and (cfg.run.env_id, cfg.run.algo) != (expect.run.env_id, expect.run.algo):
        raise CheckpointError(f"{source}: a checkpoint of {cfg.run.env_id} / {cfg.run.algo}, but the run is "
                              f"{expect.run.env_id} / {expect.run.algo}")
    info = check_env(cfg.run.env_id)
    if source.is_file():
        dims = (meta.get("obs_dim"), meta.get("num_actions"))
        if dims != (info.encoder.dim, info.num_actions):
            raise CheckpointError(f"{source}: trained on {dims[0]} features and {dims[1]} actions; {cfg.run.env_id} "
                                  f"has {info.encoder.dim} and {info.num_actions} here")
        network = algos.get(cfg.run.algo).build_acting(cfg.network, info.encoder.dim, info.num_actions)
        try:
            network.load_state_dict(acting.state)
        except (RuntimeError, KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{source}: does not fit its config's network ({type(exc).__name__}: "
                                  f"{str(exc).splitlines()[0][:200]})") from None
    else:
        network = _acting_from_learner(cfg, info, learner_bytes, source)
    return Loaded(network.eval(), cfg, info, source, meta)


def checkpoint_name(source: Path) -> str:
    """A short name for file names: ``best``, ``ckpt-000000012345`` or the file's stem."""
    if source.name == ACTING_FILE:
        return source.parent.name if source.parent.name == BEST else source.stem
    return source.name


class Policy:
    """A trained acting network that takes observations in the env's own spaces.

    ``act`` accepts one observation (the observation space's shape, or an int for a
    ``Discrete`` space) or a batch of them (one more leading axis) and returns one action or
    an array of actions, in the action space (``action_space.start`` included).

    Args:
        loaded: what ``load`` returned.
        seed: seed of the sampling in ``act(..., deterministic=False)``.
    """

    def __init__(self, loaded: Loaded, seed: int = 0) -> None:
        self.loaded = loaded
        self.network = loaded.network
        self.cfg, self.info = loaded.cfg, loaded.info
        env = make_env_fn(self.info.env_id)()
        self.observation_space: gym.Space = env.observation_space
        self.action_space: gym.Space = env.action_space
        env.close()
        behaviour = algos.get(self.cfg.run.algo).behaviour(self.cfg)
        end = float(self.cfg.run.total_env_steps)  # the behaviour policy at the end of training (DQN: epsilon_end)
        self._acting = ActingPolicy(self.network, seed, probs_fn=lambda out: behaviour(out, end))

    @property
    def env_id(self) -> str:
        return self.info.env_id

    @property
    def algo(self) -> str:
        return self.cfg.run.algo

    @property
    def source(self) -> Path:
        return self.loaded.source

    def features(self, obs: Any) -> tuple[np.ndarray, bool]:
        """Observation(s) -> (encoded features [B, F] float32, whether ``obs`` was a single observation)."""
        a = np.asarray(obs)
        space = self.observation_space
        shape = () if isinstance(space, gym.spaces.Discrete) else tuple(space.shape or ())
        if a.shape == shape:
            return self.info.encoder(a[None]), True
        if a.ndim == len(shape) + 1 and a.shape[1:] == shape:
            return self.info.encoder(a), False
        raise ValueError(f"observation of shape {a.shape}: {self.env_id} observations have shape {shape} "
                         f"(or [batch, *{shape}] for a batch)")

    def act(self, obs: Any, deterministic: bool = True) -> Any:
        """The action for one observation (an int) or the actions for a batch ([B] int64).

        Args:
            obs: one observation, or a batch of them.
            deterministic: the greedy action (the argmax); False samples the policy (for DQN:
                epsilon-greedy at its final epsilon).
        """
        x, single = self.features(obs)
        actions = self._acting.greedy(x) if deterministic else self._acting.sample(x)[0]
        actions = np.asarray(actions, np.int64) + self.info.action_start
        return int(actions[0]) if single else actions

    def act_features(self, x: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Encoded features [B, F] -> action indices [B] (0-based), as the evaluation loop wants."""
        return self._acting.greedy(x) if deterministic else self._acting.sample(x)[0]

    def probs(self, obs: Any) -> np.ndarray:
        """The policy's action probabilities, [A] for one observation or [B, A] for a batch."""
        x, single = self.features(obs)
        p = self._acting.probs(x)
        return p[0] if single else p

    def attention(self, obs: Any) -> np.ndarray:
        """Attention weights, [H, F, F] for one observation or [B, H, F, F] for a batch (query x key).

        Raises:
            ValueError: the network has no attention encoder (``network.encoder: mlp``).
        """
        x, single = self.features(obs)
        w = attention_weights(self.network, x)
        return w[0] if single else w


def attention_weights(network: torch.nn.Module, x: np.ndarray) -> np.ndarray:
    """[B, F] encoded features -> [B, H, F, F] attention weights of the acting network's encoder."""
    return attention_map.attention_weights(network, x)


def describe(loaded: Loaded) -> str:
    """One line: which checkpoint, of what, trained how far."""
    meta = loaded.meta
    best = f", greedy eval {meta['eval_return_mean']:.1f} then" if "eval_return_mean" in meta else ""
    steps = f" at {meta['env_steps']:,} env steps" if isinstance(meta.get("env_steps"), int) else ""
    return f"{loaded.source} ({loaded.cfg.run.algo} on {loaded.cfg.run.env_id}{steps}{best})"


def meta_json(loaded: Loaded) -> dict[str, Any]:
    """What an evaluation file records of the checkpoint (the config is in the run's config.yaml)."""
    return json.loads(json.dumps({k: v for k, v in loaded.meta.items() if k != "config"}, default=str))
