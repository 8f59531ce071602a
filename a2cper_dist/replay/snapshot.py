"""Exact snapshots of a PrioritizedReplay, for checkpoint/resume (msgpack via a2cper_dist.persist.serialization).

A snapshot holds the stored slots (only ``[0, size)``: the ring fills slots in order, so
nothing past ``size`` was ever written), their generations and sum-tree leaves (the internal
nodes are rebuilt on restore, and come out bit-identical because every internal node is the
float sum, or the max, of its two children), the counters, the rate limiter's counters and
offset, where beta's schedule starts, and the state of the replay's numpy Generator, so a
restored replay samples exactly what the original would.

``max_priority`` is written for readers of older versions only: the priority new transitions enter
at is the max over the stored leaves, rebuilt from them. Snapshots written before that (whose
``max_priority`` was the largest priority ever seen) still load; their stored value is checked,
then dropped.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import numpy as np

from a2cper_dist.config import ReplayConfig
from a2cper_dist.nn.features import parts
from a2cper_dist.persist.serialization import SerializationError, pack, read_file, unpack, write_atomic
from a2cper_dist.replay.prioritized import PrioritizedReplay
from a2cper_dist.replay.rows import PACKED, PackedRows, rows_kind
from a2cper_dist.runtime.types import TransitionBatch

KIND = "replay"

STRICT_FIELDS = ("capacity", "alpha")
"""ReplayConfig fields that must match on restore: the ring's size, and the exponent the stored
priorities were already raised to. The other fields (beta0, eps, min_size, rate_tolerance,
prioritized) are taken from the new config, and so are ``batch_size``, ``replay_ratio`` and
``total_env_steps`` when ``restore`` is given them (see there)."""

OBS_DTYPES = ("float32", "uint8", PACKED)
"""What the stored observations may be: features, an image's values, or a float32 row with ``uint8`` columns kept
packed (``rows.PackedRows``: each obs is then the ``uint8`` array of its packed rows); snapshots without
``obs_dtype``: float32."""
OBS_FIELDS = ("obs", "next_obs")
MAX_ACTIONS = 4096
"""Bounds the storage a snapshot can make the reader allocate, with the obs check below."""

_COUNTERS = ("inserted", "sampled", "stale_updates")
_LIMITER_COUNTERS = ("inserts", "updates", "insert_waits", "sample_waits")


def snapshot(replay: PrioritizedReplay) -> dict:
    """Everything needed to restore ``replay`` exactly; arrays are copies."""
    size = replay.size
    tree = replay.tree
    return {
        "replay_config": dataclasses.asdict(replay.cfg),
        "obs_dim": int(replay.storage.obs.shape[1]),
        "obs_dtype": PACKED if isinstance(replay.storage.obs, PackedRows) else str(replay.storage.obs.dtype),
        "num_actions": int(replay.storage.behaviour_probs.shape[1]),
        "batch_size": int(replay.batch_size),
        "total_env_steps": int(replay.total_env_steps),
        "replay_ratio": float(replay.limiter.ratio),
        "size": int(size),
        "storage": {name: _rows_state(arr, size) for name, arr in zip(TransitionBatch._fields, replay.storage)},
        "generation": np.array(replay.generation[:size]),
        "priorities": np.array(tree.nodes[tree.size : tree.size + size]),
        "max_priority": float(replay.max_priority),
        **{name: int(getattr(replay, name)) for name in _COUNTERS},
        "limiter": {name: int(getattr(replay.limiter, name)) for name in _LIMITER_COUNTERS},
        "limiter_offset": float(replay.limiter.offset),
        "beta_anneal_start": int(replay.beta_anneal_start),
        "beta_anneal_done": float(replay.beta_anneal_done),
        # PCG64's state holds 128-bit ints; serialization.pack writes them as its bigint ext.
        "rng": replay.rng.bit_generator.state,
    }


def _rows_state(rows: np.ndarray | PackedRows, size: int) -> np.ndarray:
    return np.array(rows.data[:size] if isinstance(rows, PackedRows) else rows[:size])


def _field(state: dict, key: str, types: tuple[type, ...], source: str) -> Any:
    if not isinstance(state, dict) or key not in state:
        raise SerializationError(f"{source}: replay snapshot lacks {key!r}")
    v = state[key]
    if not isinstance(v, types) or (isinstance(v, bool) and bool not in types):
        raise SerializationError(f"{source}: replay snapshot {key!r} is {type(v).__name__}, "
                                 f"expected {'/'.join(t.__name__ for t in types)}")
    return v


def _count(state: dict, key: str, source: str) -> int:
    v = _field(state, key, (int,), source)
    if v < 0:
        raise SerializationError(f"{source}: replay snapshot {key!r} is negative ({v})")
    return v


def _array(v: Any, name: str, like: np.ndarray, rows: int, source: str) -> np.ndarray:
    shape = (rows, *like.shape[1:])
    if not isinstance(v, np.ndarray) or v.dtype != like.dtype or v.shape != shape:
        got = f"{v.dtype} {v.shape}" if isinstance(v, np.ndarray) else type(v).__name__
        raise SerializationError(f"{source}: replay snapshot {name!r} is {got}, expected {like.dtype} {shape}")
    return v


def restore(state: dict, cfg: ReplayConfig, *, obs_dim: int | None = None, num_actions: int | None = None,
            batch_size: int | None = None, replay_ratio: float | None = None, total_env_steps: int | None = None,
            source: str = "<snapshot>") -> PrioritizedReplay:
    """A new PrioritizedReplay with ``cfg`` holding the snapshot ``state``.

    ``batch_size``, ``replay_ratio`` and ``total_env_steps`` (a resumed run's config; None keeps
    the snapshot's) apply from the restore on: samples have the new batch size; the rate limiter
    holds the learner to the new ratio from here, with the lead or lag it had carried over (not
    retroactively over every insert so far); beta anneals from its value now to 1 at the new
    budget (it does not jump). Snapshots without the limiter offset or beta schedule (older
    versions) restore as though neither had moved.

    Raises ``SerializationError`` when the snapshot does not fit ``cfg`` (``STRICT_FIELDS``),
    ``obs_dim`` (when given), or is inconsistent in itself (array shapes/dtypes, counters,
    generations, priorities, rng). The storage allocated is ``cfg.capacity`` rows of the stored
    obs_dim: pass ``obs_dim`` to pin it when the file is not trusted.
    """
    stored_cfg = _field(state, "replay_config", (dict,), source)
    mismatch = [f"{k}: stored {stored_cfg.get(k)!r}, config {getattr(cfg, k)!r}"
                for k in STRICT_FIELDS if stored_cfg.get(k) != getattr(cfg, k)]
    if mismatch:
        raise SerializationError(f"{source}: replay snapshot does not fit the config ({'; '.join(mismatch)})")
    stored_obs_dim = _count(state, "obs_dim", source)
    if obs_dim is not None and stored_obs_dim != obs_dim:
        raise SerializationError(f"{source}: replay snapshot has obs_dim {stored_obs_dim}, expected {obs_dim}")
    stored_dtype = _field(state, "obs_dtype", (str,), source) if "obs_dtype" in state else "float32"
    if stored_dtype not in OBS_DTYPES:
        raise SerializationError(f"{source}: replay snapshot obs_dtype {stored_dtype!r} is not one of "
                                 f"{', '.join(OBS_DTYPES)}")
    if stored_dtype == PACKED and obs_dim is None:
        raise SerializationError(f"{source}: replay snapshot stores packed observations, which need the observation's "
                                 "features to restore (obs_dim)")
    want = rows_kind(obs_dim) if obs_dim is not None else stored_dtype
    # A Dict with an image part was stored as float32 rows before its rows became uint8 (features.obs_dtype) or its
    # image columns uint8 (rows.PackedRows): its values are the same integers, converted below (and checked to be).
    widened = want in ("uint8", PACKED) and stored_dtype == "float32" and obs_dim is not None and bool(parts(obs_dim))
    if want != stored_dtype and not widened:
        raise SerializationError(f"{source}: replay snapshot stores {stored_dtype} observations, expected {want}")
    stored_actions = _count(state, "num_actions", source)
    if num_actions is not None and stored_actions != num_actions:
        raise SerializationError(f"{source}: replay snapshot has {stored_actions} actions, expected {num_actions}")
    if not 1 <= stored_actions <= MAX_ACTIONS:
        raise SerializationError(f"{source}: replay snapshot num_actions {stored_actions} is not in [1, {MAX_ACTIONS}]")
    stored_batch_size = _count(state, "batch_size", source)
    stored_total_env_steps = _count(state, "total_env_steps", source)
    stored_ratio = float(_field(state, "replay_ratio", (int, float), source))
    if not math.isfinite(stored_ratio) or stored_ratio < 0:
        raise SerializationError(f"{source}: replay snapshot replay_ratio is {stored_ratio}")
    counters = {k: _count(state, k, source) for k in _COUNTERS}
    size = _count(state, "size", source)
    if size != min(counters["inserted"], cfg.capacity):
        raise SerializationError(f"{source}: replay snapshot size {size} disagrees with inserted "
                                 f"{counters['inserted']} and capacity {cfg.capacity}")
    if "max_priority" in state:
        max_priority = float(_field(state, "max_priority", (int, float), source))
        if not (math.isfinite(max_priority) and max_priority > 0):
            raise SerializationError(f"{source}: replay snapshot max_priority is {max_priority}")
    limiter_state = _field(state, "limiter", (dict,), source)
    limiter = {k: _count(limiter_state, k, f"{source} limiter") for k in _LIMITER_COUNTERS}
    limiter_offset = float(_field(state, "limiter_offset", (int, float), source)) if "limiter_offset" in state else 0.0
    if not math.isfinite(limiter_offset):
        raise SerializationError(f"{source}: replay snapshot limiter_offset is {limiter_offset}")
    anneal_start = _count(state, "beta_anneal_start", source) if "beta_anneal_start" in state else 0
    anneal_done = float(_field(state, "beta_anneal_done", (int, float), source)) if "beta_anneal_done" in state else 0.0
    if anneal_start > counters["inserted"] or not 0.0 <= anneal_done <= 1.0:
        raise SerializationError(f"{source}: replay snapshot beta schedule (start {anneal_start}, done {anneal_done}) "
                                 f"is not within inserted {counters['inserted']} and [0, 1]")

    storage = _field(state, "storage", (dict,), source)
    if set(storage) != set(TransitionBatch._fields):
        raise SerializationError(f"{source}: replay snapshot storage has fields {sorted(map(str, storage))}, "
                                 f"expected {sorted(TransitionBatch._fields)}")
    # Checked before allocating: with size > 0 the stored obs array bounds obs_dim by the file's bytes.
    # (An empty snapshot's obs_dim is bounded by nothing: pass obs_dim when the file is not trusted.)
    obs = storage["obs"]
    if stored_dtype == PACKED:  # obs_dim is given (above): its packed width bounds the rows
        if not (isinstance(obs, np.ndarray) and obs.ndim == 2 and len(obs) == size
                and obs.shape[1] <= 4 * stored_obs_dim):
            got = obs.shape if isinstance(obs, np.ndarray) else type(obs).__name__
            raise SerializationError(f"{source}: replay snapshot 'storage.obs' is {got}, "
                                     f"expected {size} packed rows of {stored_obs_dim} features")
    elif not (isinstance(obs, np.ndarray) and obs.shape == (size, stored_obs_dim)):
        got = obs.shape if isinstance(obs, np.ndarray) else type(obs).__name__
        raise SerializationError(f"{source}: replay snapshot 'storage.obs' is {got}, "
                                 f"expected ({size}, {stored_obs_dim})")

    replay = PrioritizedReplay(cfg, stored_obs_dim if obs_dim is None else obs_dim, stored_actions,
                               stored_batch_size, stored_ratio, stored_total_env_steps,
                               obs_type=None if want == PACKED else np.dtype(want).type)

    for name, dst in zip(TransitionBatch._fields, replay.storage):
        if name not in OBS_FIELDS:
            dst[:size] = _array(storage[name], f"storage.{name}", dst, size, source)
        elif widened:
            _restore_widened(dst, _array(storage[name], f"storage.{name}", np.zeros((0, stored_obs_dim), np.float32),
                                         size, source), size, f"{source}: replay snapshot 'storage.{name}'")
        else:  # packed rows: their uint8 array as stored
            rows = dst.data if isinstance(dst, PackedRows) else dst
            rows[:size] = _array(storage[name], f"storage.{name}", rows, size, source)

    generation = _array(state.get("generation"), "generation", replay.generation, size, source)
    # Slot s holds the newest insert g < inserted with g = s (mod capacity).
    slots = np.arange(size, dtype=np.int64)
    expected = slots + cfg.capacity * ((counters["inserted"] - 1 - slots) // cfg.capacity)
    if not np.array_equal(generation, expected):
        raise SerializationError(f"{source}: replay snapshot generations disagree with inserted {counters['inserted']}")
    replay.generation[:size] = generation

    priorities = _array(state.get("priorities"), "priorities", replay.tree.nodes, size, source)
    if not (np.all(np.isfinite(priorities)) and np.all(priorities >= 0)):
        raise SerializationError(f"{source}: replay snapshot priorities must be finite and >= 0")
    replay.tree.update(slots, priorities)  # rebuilds the internal nodes (sums and maxes)

    for k, v in counters.items():
        setattr(replay, k, v)
    for k, v in limiter.items():
        setattr(replay.limiter, k, v)
    replay.limiter.offset = limiter_offset
    replay.beta_anneal_start, replay.beta_anneal_done = anneal_start, anneal_done
    if batch_size is not None:
        replay.batch_size = batch_size
    if replay_ratio is not None:
        replay.limiter.set_ratio(replay_ratio)
    if total_env_steps is not None:
        replay.set_total_env_steps(total_env_steps)

    rng = _field(state, "rng", (dict,), source)
    kind = type(replay.rng.bit_generator).__name__
    if rng.get("bit_generator") != kind:
        raise SerializationError(f"{source}: replay snapshot rng is {rng.get('bit_generator')!r}, expected {kind!r}")
    try:
        replay.rng.bit_generator.state = rng
    except (TypeError, ValueError, KeyError, OverflowError) as e:
        raise SerializationError(f"{source}: replay snapshot rng state is invalid ({type(e).__name__}: {e})") from None
    return replay


def _restore_widened(dst: np.ndarray | PackedRows, stored: np.ndarray, size: int, what: str) -> None:
    """Float32 rows an earlier version wrote, into uint8 rows or a ``PackedRows``: its uint8 columns' values must be
    integers in [0, 255] (refused, not rounded)."""
    spans = dst.packing.spans if isinstance(dst, PackedRows) else ((0, stored.shape[1]),)
    for a, b in spans:
        if not np.array_equal(stored[:, a:b], np.clip(np.round(stored[:, a:b]), 0, 255)):
            raise SerializationError(f"{what} holds values that are not integers in [0, 255], which this "
                                     "observation's uint8 columns need")
    dst[:size] = stored


def to_bytes(replay: PrioritizedReplay) -> bytes:
    return pack(KIND, snapshot(replay))


def from_bytes(data: bytes, cfg: ReplayConfig, max_bytes: int, *, obs_dim: int | None = None,
               num_actions: int | None = None, batch_size: int | None = None, replay_ratio: float | None = None,
               total_env_steps: int | None = None, source: str = "<bytes>") -> PrioritizedReplay:
    return restore(unpack(data, KIND, max_bytes=max_bytes, source=source), cfg, obs_dim=obs_dim,
                   num_actions=num_actions, batch_size=batch_size, replay_ratio=replay_ratio,
                   total_env_steps=total_env_steps, source=source)


def save(replay: PrioritizedReplay, path: str | os.PathLike, max_bytes: int) -> int:
    """Writes ``replay``'s snapshot atomically to ``path``; returns its size in bytes.

    Refuses (before writing) a snapshot larger than ``max_bytes``, which ``load`` could not read back.
    """
    data = pack(KIND, snapshot(replay))
    if len(data) > max_bytes:
        raise SerializationError(f"{path}: replay snapshot of {len(data)} bytes exceeds max_bytes={max_bytes}")
    write_atomic(path, data)
    return len(data)


def load(path: str | os.PathLike, cfg: ReplayConfig, max_bytes: int, *,
         obs_dim: int | None = None, num_actions: int | None = None) -> PrioritizedReplay:
    """The replay ``save`` wrote to ``path``, restored with ``cfg``."""
    return restore(read_file(path, KIND, max_bytes=max_bytes), cfg, obs_dim=obs_dim, num_actions=num_actions,
                   source=str(path))
