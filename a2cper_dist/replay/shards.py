"""Replay shards: ``replay.shards`` replay stores, each its own actor, as one replay. No Ray.

Worker ``i`` pushes to shard ``i % shards``; each shard is a ``PrioritizedReplay`` of ``capacity / shards``
slots with its own rate limiter, beta schedule and random stream (``shard_config``). The learner sends each
sample request to one shard, picked in proportion to the shards' priority masses (``ShardPicker``), so a
transition is drawn with probability ``p_i / sum of all p``, as from one replay of every transition. The
importance weights a shard computes are then those of the whole replay: they are normalised by their batch's
largest weight, so the total mass and size cancel (``(N P(i)) ** -beta / max_j (N P(j)) ** -beta`` depends only
on the priorities in the batch).

The shards are balanced by construction (``replay.shards`` divides the workers, which all push at the same
rate), so each one's limiter holds its own share of the learner's updates to ``replay_ratio`` times its inserts.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from a2cper_dist.config import Config
from a2cper_dist.persist.serialization import SerializationError, kind_of, pack, unpack

KIND = "replay-shards"

SHARD_SEED_STRIDE = 1_000_003
"""Shard ``s`` samples with seed ``run.seed + s * SHARD_SEED_STRIDE``: shard 0's is the run's, as one replay's."""


def shard_of(worker: int, shards: int) -> int:
    """The shard worker ``worker`` pushes to."""
    return worker % shards


def shard_config(cfg: Config, shard: int) -> Config:
    """The config shard ``shard`` of ``cfg.replay.shards`` is built from: its share of the capacity, of ``min_size``
    (at least one batch) and of the env-step budget (its beta anneals over its own inserts), and its own seed.
    One shard: ``cfg`` itself."""
    n = cfg.replay.shards
    if n == 1:
        return cfg
    replay = dataclasses.replace(cfg.replay, capacity=cfg.replay.capacity // n,
                                 min_size=max(math.ceil(cfg.replay.min_size / n), cfg.learner.batch_size))
    run = dataclasses.replace(cfg.run, total_env_steps=max(cfg.run.total_env_steps // n, 1),
                              seed=cfg.run.seed + shard * SHARD_SEED_STRIDE)
    return dataclasses.replace(cfg, replay=replay, run=run)


STARVED_PICKS = 16


class ShardPicker:
    """Which shard the next sample request goes to: smooth weighted round robin over the shards' priority masses.

    Each pick adds every shard's share of the total mass to its credit and takes the shard with the most, which
    then pays 1. Over any run of picks each shard's count stays within one of its share times the picks, where
    drawing at random would drift by the square root of the picks (and stall on a shard whose rate limiter is
    ahead). A mass is the shard's ``priority_sum`` as its last reply gave it; until then all are equal.
    """

    def __init__(self, shards: int) -> None:
        self.mass = np.ones(shards)
        self.credit = np.zeros(shards)
        self.resting = np.zeros(shards, np.int64)
        """Picks each shard sits out after its rate limiter held a request back (``starved``)."""

    def observe(self, shard: int, mass: float) -> None:
        if math.isfinite(mass) and mass > 0:
            self.mass[shard] = mass

    def starved(self, shard: int) -> None:
        """Shard ``shard`` could not serve (its rate limiter: no new inserts for now): the others take its share for
        the next ``STARVED_PICKS`` picks. A shard whose workers are spent or retired serves no more than that."""
        self.resting[shard] = STARVED_PICKS
        self.credit[shard] = 0.0

    def pick(self) -> int:
        able = self.resting == 0
        if not able.any():  # every shard held back: ask them in turn again
            self.resting[:] = 0
            able[:] = True
        share = np.where(able, self.mass, 0.0)
        self.credit += share / share.sum()
        shard = int(np.argmax(np.where(able, self.credit, -np.inf)))
        self.credit[shard] -= 1.0
        self.resting = np.maximum(self.resting - 1, 0)
        return shard


SUMMED = ("size", "capacity", "inserted", "sampled", "priority_sum", "insert_waits", "sample_waits",
          "stale_updates", "retired_pushes_dropped")


def merge_stats(stats: list[dict[str, Any]]) -> dict[str, Any]:
    """The shards' ``stats`` as one replay's: counts and masses summed, the largest priority, beta's mean, and each
    shard's inserts and samples (``inserted_per_shard``, ``sampled_per_shard``). One shard: its own."""
    if len(stats) == 1:
        return stats[0]
    out: dict[str, Any] = {key: sum(s[key] for s in stats) for key in SUMMED if key in stats[0]}
    out["priority_max"] = max(s["priority_max"] for s in stats)
    out["beta"] = sum(s["beta"] for s in stats) / len(stats)
    out["shards"] = len(stats)
    out["inserted_per_shard"] = [s["inserted"] for s in stats]
    out["sampled_per_shard"] = [s["sampled"] for s in stats]
    return out


def join_snapshots(parts: list[bytes]) -> bytes:
    """The checkpoint's replay bytes: one shard's snapshot as it is, several in one envelope of their own kind."""
    if len(parts) == 1:
        return parts[0]
    return pack(KIND, {"shards": list(parts)})


def split_snapshots(data: bytes, shards: int, max_bytes: int, source: str) -> list[bytes]:
    """Each shard's snapshot bytes from ``join_snapshots``'s, for a run of ``shards`` shards; a checkpoint of
    another number of shards is refused (``SerializationError``, one line that says how to resume it)."""
    parts = [data]  # one replay's snapshot (or no snapshot at all: the shard's reader says what is wrong with it)
    if kind_of(data, max_bytes) == KIND:
        held = unpack(data, KIND, max_bytes=max_bytes, source=source).get("shards")
        if not isinstance(held, list) or not held or not all(isinstance(p, bytes) for p in held):
            raise SerializationError(f"{source}: replay shards snapshot has no list of shards")
        parts = held
    if len(parts) != shards:
        raise SerializationError(f"{source}: the checkpoint holds {len(parts)} replay shard(s) and this run asks for "
                                 f"replay.shards={shards}: resume it with --set replay.shards={len(parts)}")
    return parts
