"""The data store an algorithm needs (prioritized replay, or the on-policy queue), and its snapshots."""

from __future__ import annotations

from typing import cast

from a2cper_dist.algos.defaults import ON_POLICY
from a2cper_dist.config import Config
from a2cper_dist.replay import onpolicy
from a2cper_dist.replay import snapshot as replay_snapshot
from a2cper_dist.replay.onpolicy import OnPolicyQueue
from a2cper_dist.replay.prioritized import PrioritizedReplay

Store = PrioritizedReplay | OnPolicyQueue


def make_store(cfg: Config, obs_dim: int, num_actions: int) -> Store:
    if cfg.run.algo in ON_POLICY:
        return OnPolicyQueue(cfg.learner.batch_size, cfg.replay.rate_tolerance, obs_dim, num_actions)
    return PrioritizedReplay(cfg.replay, obs_dim, num_actions, cfg.learner.batch_size, cfg.learner.replay_ratio,
                             cfg.run.total_env_steps, seed=cfg.run.seed)


def to_bytes(store: Store) -> bytes:
    if isinstance(store, OnPolicyQueue):
        return onpolicy.to_bytes(store)
    return replay_snapshot.to_bytes(store)


def from_bytes(data: bytes, cfg: Config, obs_dim: int, num_actions: int, source: str) -> Store:
    """The store a checkpoint holds, checked against this run's config and env (limits before parsing).

    ``learner.batch_size``, ``learner.replay_ratio`` and ``run.total_env_steps`` are this config's,
    not the checkpoint's: a resume with ``--set`` changes them from the checkpoint on (how, for the
    replay: ``replay.snapshot.restore``; the on-policy queue is built from this config).
    """
    if cfg.run.algo in ON_POLICY:
        queue = cast(OnPolicyQueue, make_store(cfg, obs_dim, num_actions))  # on-policy: make_store built the queue
        return onpolicy.from_bytes(data, queue, cfg.checkpoint.max_bytes, source)
    return replay_snapshot.from_bytes(data, cfg.replay, cfg.checkpoint.max_bytes, obs_dim=obs_dim,
                                      num_actions=num_actions, batch_size=cfg.learner.batch_size,
                                      replay_ratio=cfg.learner.replay_ratio,
                                      total_env_steps=cfg.run.total_env_steps, source=source)
