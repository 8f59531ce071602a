"""The data store an algorithm needs (prioritized replay, or the on-policy queue), and its snapshots."""

from __future__ import annotations

from typing import cast

from a2cper_dist.algos.defaults import ON_POLICY
from a2cper_dist.config import Config
from a2cper_dist.replay import onpolicy, shards
from a2cper_dist.replay import snapshot as replay_snapshot
from a2cper_dist.replay.onpolicy import OnPolicyQueue
from a2cper_dist.replay.prioritized import PrioritizedReplay

Store = PrioritizedReplay | OnPolicyQueue


def make_store(cfg: Config, obs_dim: int, num_actions: int) -> Store:
    if cfg.run.algo in ON_POLICY:
        return OnPolicyQueue(cfg.learner.batch_size, cfg.replay.rate_tolerance, obs_dim, num_actions)
    return PrioritizedReplay(cfg.replay, obs_dim, num_actions, cfg.learner.batch_size, cfg.learner.replay_ratio,
                             cfg.run.total_env_steps, seed=cfg.run.seed)


def make_stores(cfg: Config, obs_dim: int, num_actions: int) -> list[Store]:
    """One store per replay shard (``replay.shards``; the on-policy queue is one)."""
    return [make_store(shards.shard_config(cfg, s), obs_dim, num_actions) for s in range(cfg.replay.shards)]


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


def stores_to_bytes(parts: list[bytes]) -> bytes:
    """The checkpoint's replay bytes from each shard's ``to_bytes`` (one shard: its bytes as they are)."""
    return shards.join_snapshots(parts)


def stores_from_bytes(data: bytes, cfg: Config, obs_dim: int, num_actions: int, source: str) -> list[Store]:
    """Each shard's store from a checkpoint's replay bytes (``from_bytes`` for each, with its shard's config)."""
    parts = shard_bytes(data, cfg, source)
    return [from_bytes(part, shards.shard_config(cfg, s), obs_dim, num_actions,
                       source if len(parts) == 1 else f"{source} (shard {s})") for s, part in enumerate(parts)]


def shard_bytes(data: bytes, cfg: Config, source: str) -> list[bytes]:
    """Each shard's part of a checkpoint's replay bytes, not decoded (each replay actor decodes its own)."""
    return shards.split_snapshots(data, cfg.replay.shards, cfg.checkpoint.max_bytes, source)
