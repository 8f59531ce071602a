"""OnPolicyQueue: FIFO, each transition once, bounded, exact snapshots."""

from __future__ import annotations

import numpy as np
import pytest

from a2cper_dist.persist.serialization import SerializationError
from a2cper_dist.replay import onpolicy
from a2cper_dist.replay.onpolicy import OnPolicyQueue
from a2cper_dist.runtime.types import TransitionBatch


def chunk(start: int, n: int) -> TransitionBatch:
    """Transitions whose reward is their insertion number."""
    ids = np.arange(start, start + n)
    return TransitionBatch(
        obs=np.stack([ids, ids], 1).astype(np.float32), action=ids % 2, reward=ids.astype(np.float32),
        next_obs=np.stack([ids, ids], 1).astype(np.float32) + 1, discount=np.full(n, 0.9, np.float32),
        terminated=np.zeros(n, np.float32), behaviour_probs=np.full((n, 2), 0.5, np.float32))


def test_samples_in_arrival_order_each_once_across_chunk_borders() -> None:
    q = OnPolicyQueue(batch_size=4, tolerance_batches=3, obs_dim=2, num_actions=2)
    q.add(chunk(0, 3))
    assert not q.limiter.can_sample(1)
    q.add(chunk(3, 7))
    assert q.limiter.can_sample(2) and not q.limiter.can_sample(3)
    s = q.sample(2)
    assert s.data.reward.shape == (2, 4) and s.data.obs.shape == (2, 4, 2)
    assert s.data.reward.ravel().tolist() == list(range(8))
    assert (s.weights == 1).all()
    q.add(chunk(10, 2))
    assert q.sample(1).data.reward.ravel().tolist() == [8, 9, 10, 11]
    assert q.size == 0 and q.sampled == 12 and q.inserted == 12
    with pytest.raises(ValueError):
        q.sample(1)


def test_inserts_wait_once_the_bound_is_reached() -> None:
    q = OnPolicyQueue(batch_size=4, tolerance_batches=2, obs_dim=2, num_actions=2)
    q.add(chunk(0, 7))
    assert q.limiter.can_insert()
    q.add(chunk(7, 1))
    assert not q.limiter.can_insert()  # 8 = 2 batches queued
    q.sample(1)
    assert q.limiter.can_insert()


def test_snapshot_round_trip_and_refusals() -> None:
    q = OnPolicyQueue(batch_size=4, tolerance_batches=3, obs_dim=2, num_actions=2)
    q.add(chunk(0, 6))
    q.sample(1)
    data = onpolicy.to_bytes(q)
    r = onpolicy.from_bytes(data, OnPolicyQueue(4, 3, 2, 2), max_bytes=1 << 20)
    assert (r.size, r.inserted, r.sampled, r.limiter.updates) == (2, 6, 4, 1)
    q.add(chunk(6, 2))
    r.add(chunk(6, 2))
    np.testing.assert_array_equal(q.sample(1).data.reward, r.sample(1).data.reward)
    with pytest.raises(SerializationError, match="num_actions"):
        onpolicy.from_bytes(data, OnPolicyQueue(4, 3, 2, 3), max_bytes=1 << 20, source="replay.msgpack")
    with pytest.raises(SerializationError, match="replay.msgpack"):
        onpolicy.from_bytes(data[:-5], OnPolicyQueue(4, 3, 2, 2), max_bytes=1 << 20, source="replay.msgpack")
