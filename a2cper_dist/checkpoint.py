"""The learner's part of a checkpoint: networks, targets, optimizer, counters and RNG, exactly.

Saved with ``torch.save`` and read back only with ``torch.load(weights_only=True)`` (tensors,
numbers, strings, lists and dicts; never arbitrary objects), and never retried without it.
Wiring it into periodic checkpoints and ``--resume`` is the next step (README, "Faults").
"""

from __future__ import annotations

import io
from typing import Any

import torch

from a2cper_dist.histogram import Histogram
from a2cper_dist.learner import Learner

SCHEMA_VERSION = 1
KIND = "a2cper-learner"


class CheckpointError(ValueError):
    """A checkpoint part that cannot be used; the message names it and says why."""


def learner_state(learner: Learner) -> dict[str, Any]:
    return {
        "kind": KIND, "schema": SCHEMA_VERSION,
        "actor": learner.actor.state_dict(), "critic": learner.critic.state_dict(),
        "target_actor": learner.target_actor.state_dict(), "target_critic": learner.target_critic.state_dict(),
        "optimizer": learner.optimizer.state_dict(),
        "updates": learner.updates, "weights_version": learner.weights_version,
        "busy_seconds": learner.busy_seconds, "skipped_updates": learner.skipped_updates,
        "update_seconds": learner.update_seconds.to_dict(), "torch_rng": torch.get_rng_state(),
    }


def save_learner(learner: Learner) -> bytes:
    buf = io.BytesIO()
    torch.save(learner_state(learner), buf)
    return buf.getvalue()


def load_learner(learner: Learner, data: bytes, source: str = "<bytes>") -> None:
    """Restores ``learner`` in place from ``save_learner``'s bytes."""
    try:
        state = torch.load(io.BytesIO(data), map_location=learner.device, weights_only=True)
    except Exception as exc:  # weights_only refuses pickled objects; truncated files fail to parse
        raise CheckpointError(f"{source}: not a loadable learner checkpoint ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or state.get("kind") != KIND:
        raise CheckpointError(f"{source}: not a learner checkpoint")
    if state.get("schema") != SCHEMA_VERSION:
        raise CheckpointError(f"{source}: schema version {state.get('schema')!r}, this code reads {SCHEMA_VERSION}")
    try:
        learner.actor.load_state_dict(state["actor"])
        learner.critic.load_state_dict(state["critic"])
        learner.target_actor.load_state_dict(state["target_actor"])
        learner.target_critic.load_state_dict(state["target_critic"])
        learner.optimizer.load_state_dict(state["optimizer"])
        learner.updates, learner.weights_version = int(state["updates"]), int(state["weights_version"])
        learner.busy_seconds, learner.skipped_updates = float(state["busy_seconds"]), int(state["skipped_updates"])
        learner.update_seconds = Histogram.from_dict(state["update_seconds"])
        torch.set_rng_state(state["torch_rng"])
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{source}: does not fit this config's networks ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None
