"""The learner's part of a checkpoint: networks, targets, optimizer, counters and RNG, exactly.

Saved with ``torch.save`` and read back only with ``torch.load(weights_only=True)`` (tensors,
numbers, strings, lists and dicts; never arbitrary objects), and never retried without it.
"""

from __future__ import annotations

import dataclasses
import io
import warnings
from typing import Any

import torch

from a2cper_dist.config import Config
from a2cper_dist.persist.errors import CheckpointError
from a2cper_dist.runtime.learner import Learner
from a2cper_dist.telemetry.histogram import Histogram

LEARNER_KIND = "a2cper-learner"
LEARNER_STATE_VERSION = 3
"""The layout of ``learner.pt``. 3: the stacked learner's optimizer (``stacked-adam``) for A2CPER.

Version 2 was written both before and after the stacked learner (2026-12-15); a version-2 file
whose A2CPER optimizer is the per-network ``torch.optim.Adam`` of before is refused by name, and
any other version-2 file is read (its layout is version 3's).
"""
READS = (2, LEARNER_STATE_VERSION)


def learner_state(learner: Learner) -> dict[str, Any]:
    assert learner.algo.optimizer is not None  # every algorithm makes one
    return {
        "kind": LEARNER_KIND, "schema": LEARNER_STATE_VERSION, "algo": learner.algo.name,
        "networks": {name: m.state_dict() for name, m in learner.algo.networks.items()},
        "optimizer": learner.algo.optimizer.state_dict(),
        "updates": learner.updates, "weights_version": learner.weights_version,
        "busy_seconds": learner.busy_seconds, "skipped_updates": learner.skipped_updates,
        "update_seconds": learner.update_seconds.to_dict(), "torch_rng": torch.get_rng_state(),
    }


def save_learner(learner: Learner) -> bytes:
    buf = io.BytesIO()
    torch.save(learner_state(learner), buf)
    return buf.getvalue()


def _before_stacked(state: dict[str, Any]) -> bool:
    """A version-2 A2CPER state whose optimizer is a ``torch.optim.Adam`` (written before the stacked learner)."""
    optimizer = state.get("optimizer")
    return (state.get("schema") == 2 and state.get("algo") == "a2cper" and isinstance(optimizer, dict)
            and optimizer.get("kind") != "stacked-adam" and "param_groups" in optimizer)


def load_learner(learner: Learner, data: bytes, source: str = "<bytes>") -> None:
    """Restores ``learner`` in place from ``save_learner``'s bytes."""
    try:
        state = torch.load(io.BytesIO(data), map_location=learner.device, weights_only=True)
    except Exception as exc:  # weights_only refuses pickled objects; truncated files fail to parse
        raise CheckpointError(f"{source}: not a loadable learner checkpoint ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None
    if not isinstance(state, dict) or state.get("kind") != LEARNER_KIND:
        raise CheckpointError(f"{source}: not a learner checkpoint")
    if state.get("schema") not in READS:
        raise CheckpointError(f"{source}: learner state schema version {state.get('schema')!r}, this code reads "
                              f"{LEARNER_STATE_VERSION}")
    if _before_stacked(state):
        raise CheckpointError(f"{source}: learner state schema version 2 written before the stacked learner "
                              f"(2026-12-15), this code reads {LEARNER_STATE_VERSION}: start a new run, or use the "
                              "version that wrote it")
    if state.get("algo") != learner.algo.name:
        raise CheckpointError(f"{source}: holds a {state.get('algo')!r} learner, this run is {learner.algo.name!r}")
    try:
        networks = state["networks"]
        if set(networks) != set(learner.algo.networks):
            raise KeyError(f"networks {sorted(networks)}, expected {sorted(learner.algo.networks)}")
        for name, module in learner.algo.networks.items():
            module.load_state_dict(networks[name])
        assert learner.algo.optimizer is not None  # every algorithm makes one
        learner.algo.optimizer.load_state_dict(state["optimizer"])
        learner.algo.updates, learner.weights_version = int(state["updates"]), int(state["weights_version"])
        learner.busy_seconds, learner.skipped_updates = float(state["busy_seconds"]), int(state["skipped_updates"])
        learner.update_seconds = Histogram.from_dict(state["update_seconds"])
        torch.set_rng_state(state["torch_rng"])
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{source}: does not fit this config's networks ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0][:200]})") from None


def learner_on_cpu(cfg: Config, obs_dim: int, num_actions: int, data: bytes, source: str) -> Learner:
    """A learner restored from ``data`` on the CPU (the caller may lack the run's GPU), leaving this process's
    torch RNG and thread count as they were: ``--resume`` checks a checkpoint with it, and ``load`` takes
    the acting network out of it.

    Raises:
        CheckpointError: ``data`` is not a learner of this config (see ``load_learner``).
    """
    on_cpu = dataclasses.replace(cfg, learner=dataclasses.replace(cfg.learner, device="cpu"))
    rng, threads = torch.get_rng_state(), torch.get_num_threads()
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of a file it then refuses
            warnings.simplefilter("ignore")
            learner = Learner(on_cpu, obs_dim, num_actions)
            load_learner(learner, data, source=source)
    finally:
        torch.set_rng_state(rng)
        torch.set_num_threads(threads)
    return learner
