"""The on-policy data path: a bounded FIFO of fresh transitions, each sampled once. No Ray.

It has the replay's interface (``add``, ``sample``, ``update_priorities``, ``stats``, a
``limiter``), so the same actors and backends carry both. Inserts wait while ``bound``
transitions are queued, which keeps the env workers at most ``replay.rate_tolerance``
batches ahead of the learner (the data's staleness, in updates).
"""

from __future__ import annotations

import collections
from typing import cast

import numpy as np

from a2cper_dist.nn.features import obs_dtype
from a2cper_dist.persist.serialization import SerializationError, pack, unpack
from a2cper_dist.runtime.types import SampledBatch, TransitionBatch

KIND = "onpolicy-queue"
_COUNTERS = ("inserted", "sampled")
_LIMITER_COUNTERS = ("inserts", "updates", "insert_waits", "sample_waits")


class QueueLimiter:
    """Samples wait for K whole batches; inserts wait while ``bound`` transitions are queued."""

    def __init__(self, queue: OnPolicyQueue, bound: int) -> None:
        self.queue = queue
        self.bound = bound
        self.inserts = 0
        self.updates = 0
        self.insert_waits = 0
        self.sample_waits = 0

    def can_insert(self) -> bool:
        return self.queue.size < self.bound

    def can_sample(self, num_batches: int) -> bool:
        return self.queue.size >= num_batches * self.queue.batch_size


class OnPolicyQueue:
    def __init__(self, batch_size: int, tolerance_batches: float, obs_dim: int, num_actions: int) -> None:
        self.batch_size = batch_size
        self.obs_dim, self.num_actions = obs_dim, num_actions
        self.chunks: collections.deque[TransitionBatch] = collections.deque()
        self.size = 0
        self.inserted = 0
        self.sampled = 0
        self.limiter = QueueLimiter(self, max(1, int(tolerance_batches)) * batch_size)

    def add(self, batch: TransitionBatch) -> None:
        self.chunks.append(batch)
        self.size += len(batch)
        self.inserted += len(batch)
        self.limiter.inserts += len(batch)

    def sample(self, num_batches: int = 1) -> SampledBatch:
        """The oldest K * B transitions, removed; arrays [K, B, ...], weights all 1."""
        k, b = num_batches, self.batch_size
        need = k * b
        if self.size < need:
            raise ValueError(f"{self.size} transitions queued, {need} asked for")
        taken, got = [], 0
        while got < need:
            chunk = self.chunks.popleft()
            if got + len(chunk) > need:
                cut = need - got
                self.chunks.appendleft(chunk.slice(cut, len(chunk)))
                chunk = chunk.slice(0, cut)
            taken.append(chunk)
            got += len(chunk)
        data = TransitionBatch.concat(taken)
        data = TransitionBatch(*(a.reshape(k, b, *a.shape[1:]) for a in data))
        first = self.sampled
        self.size -= need
        self.sampled += need
        self.limiter.updates += k
        ids = np.arange(first, first + need, dtype=np.int64).reshape(k, b)
        return SampledBatch(data, ids, ids, np.ones((k, b), np.float32))

    def update_priorities(self, indices: np.ndarray, generations: np.ndarray, priorities: np.ndarray) -> int:
        return 0  # on-policy data is used once: no priorities

    def stats(self) -> dict[str, float]:
        return {"size": self.size, "capacity": self.limiter.bound, "inserted": self.inserted, "sampled": self.sampled,
                "priority_sum": 0.0, "priority_max": 0.0, "beta": 1.0,
                "insert_waits": self.limiter.insert_waits, "sample_waits": self.limiter.sample_waits,
                "stale_updates": 0}


def to_bytes(queue: OnPolicyQueue) -> bytes:
    """The queued transitions and the counters (msgpack, no pickle)."""
    data = TransitionBatch.concat(list(queue.chunks)) if queue.chunks else None
    return pack(KIND, {
        "obs_dim": queue.obs_dim, "num_actions": queue.num_actions, "batch_size": queue.batch_size,
        "storage": {} if data is None else dict(zip(TransitionBatch._fields, data)),
        **{name: int(getattr(queue, name)) for name in _COUNTERS},
        "limiter": {name: int(getattr(queue.limiter, name)) for name in _LIMITER_COUNTERS},
    })


def from_bytes(data: bytes, queue: OnPolicyQueue, max_bytes: int, source: str = "<bytes>") -> OnPolicyQueue:
    """Fills the empty ``queue`` (built from the config) with a snapshot's transitions and counters."""
    state = unpack(data, KIND, max_bytes=max_bytes, source=source)

    def bad(problem: str) -> SerializationError:
        return SerializationError(f"{source}: on-policy queue snapshot {problem}")

    for key, want in (("obs_dim", queue.obs_dim), ("num_actions", queue.num_actions)):
        if state.get(key) != want:
            raise bad(f"has {key} {state.get(key)!r}, expected {want}")
    counters = {name: state.get(name) for name in _COUNTERS}
    limiter = cast(dict, state.get("limiter") if isinstance(state.get("limiter"), dict) else {})
    counters_l = {name: limiter.get(name) for name in _LIMITER_COUNTERS}
    for name, v in {**counters, **counters_l}.items():
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise bad(f"counter {name!r} is {v!r}")
    storage = state.get("storage")
    if not isinstance(storage, dict):
        raise bad("lacks its storage")
    if storage:
        if set(storage) != set(TransitionBatch._fields):
            raise bad(f"storage has fields {sorted(map(str, storage))}")
        arrays = [storage[name] for name in TransitionBatch._fields]
        if not all(isinstance(a, np.ndarray) and len(a) == len(arrays[0]) for a in arrays):
            raise bad("storage arrays differ in length or are not arrays")
        expected = {"obs": (queue.obs_dim,), "next_obs": (queue.obs_dim,), "behaviour_probs": (queue.num_actions,)}
        for name, a in zip(TransitionBatch._fields, arrays):
            dtype = np.int64 if name == "action" else obs_dtype(queue.obs_dim) if name in ("obs", "next_obs") \
                else np.float32
            if a.shape[1:] != expected.get(name, ()) or a.dtype != dtype:
                raise bad(f"storage {name!r} is {a.dtype} {a.shape}")
        batch = TransitionBatch(*(np.array(a) for a in arrays))
        queue.chunks.append(batch)
        queue.size = len(batch)
    for name, v in counters.items():
        setattr(queue, name, v)
    for name, v in counters_l.items():
        setattr(queue.limiter, name, v)
    return queue
