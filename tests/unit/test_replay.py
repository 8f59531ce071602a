"""PrioritizedReplay (ring storage, priorities, IS weights, beta) and RateLimiter."""

from __future__ import annotations

import numpy as np
import pytest

from a2cper_dist.config import ReplayConfig
from a2cper_dist.replay import PrioritizedReplay, RateLimiter
from a2cper_dist.runtime.types import TransitionBatch

OBS_DIM = 2


def make_batch(start: int, n: int) -> TransitionBatch:
    """n transitions tagged by id = start..start+n-1 (in obs[:, 0], action, reward)."""
    ids = np.arange(start, start + n)
    return TransitionBatch(
        obs=np.stack([ids, -ids], axis=1).astype(np.float32),
        action=ids.astype(np.int64),
        reward=ids.astype(np.float32),
        next_obs=np.stack([ids + 1, -ids - 1], axis=1).astype(np.float32),
        discount=np.full(n, 0.9, np.float32),
        terminated=(ids % 2).astype(np.float32),
        behaviour_probs=np.full((n, 2), 0.5, np.float32),
    )


def make_replay(capacity: int = 4, min_size: int = 1, batch_size: int = 2, prioritized: bool = True,
                beta0: float = 0.4, total_env_steps: int = 1000, seed: int = 0,
                tolerance: float = 10.0) -> PrioritizedReplay:
    cfg = ReplayConfig(capacity=capacity, min_size=min_size, prioritized=prioritized, beta0=beta0,
                       rate_tolerance=tolerance)
    return PrioritizedReplay(cfg, OBS_DIM, 2, batch_size, replay_ratio=1.0, total_env_steps=total_env_steps, seed=seed)


# --- ring storage -------------------------------------------------------------------------


def test_ring_overwrites_oldest_and_caps_size() -> None:
    rp = make_replay(capacity=4)
    rp.add(make_batch(0, 3))  # ids 0,1,2 -> slots 0,1,2
    assert rp.size == 3
    rp.add(make_batch(3, 3))  # ids 3,4,5 -> slots 3,0,1
    assert rp.size == 4 and rp.inserted == 6
    np.testing.assert_array_equal(rp.storage.action, [4, 5, 2, 3])
    np.testing.assert_array_equal(rp.storage.obs[:, 0], [4, 5, 2, 3])
    np.testing.assert_array_equal(rp.storage.next_obs[:, 1], [-5, -6, -3, -4])
    np.testing.assert_array_equal(rp.storage.terminated, [0, 1, 0, 1])
    np.testing.assert_array_equal(rp.generation, [4, 5, 2, 3])


def test_batch_larger_than_capacity_keeps_the_newest() -> None:
    rp = make_replay(capacity=4)
    rp.add(make_batch(0, 10))  # ids 6..9 survive, id i in slot i % 4
    assert rp.size == 4 and rp.inserted == 10
    np.testing.assert_array_equal(rp.storage.action, [8, 9, 6, 7])
    np.testing.assert_array_equal(rp.generation, [8, 9, 6, 7])


def test_oversized_batch_counts_every_insert_in_limiter() -> None:
    rp = make_replay(capacity=4)
    rp.add(make_batch(0, 10))
    assert rp.limiter.inserts == 10 == rp.inserted


def test_sampled_data_matches_slots() -> None:
    rp = make_replay(capacity=8, batch_size=5)
    rp.add(make_batch(0, 8))
    s = rp.sample(3)
    assert s.indices.shape == (3, 5) and s.weights.shape == (3, 5) and s.generations.shape == (3, 5)
    assert s.data.obs.shape == (3, 5, OBS_DIM)
    np.testing.assert_array_equal(s.data.action, s.indices)  # id i lives in slot i
    np.testing.assert_array_equal(s.data.reward, s.indices.astype(np.float32))
    np.testing.assert_array_equal(s.generations, s.indices)
    assert rp.sampled == 15 and rp.limiter.updates == 3


# --- priorities ---------------------------------------------------------------------------


def test_new_items_enter_at_max_priority() -> None:
    rp = make_replay(capacity=8)
    rp.add(make_batch(0, 4))
    np.testing.assert_allclose(rp.tree.get(np.arange(4)), 1.0)  # initial max priority is 1
    applied = rp.update_priorities(np.array([0, 1]), np.array([0, 1]), np.array([5.0, 0.5]))
    assert applied == 2 and rp.max_priority == 5.0
    rp.add(make_batch(4, 2))
    np.testing.assert_allclose(rp.tree.get(np.arange(6)), [5.0, 0.5, 1.0, 1.0, 5.0, 5.0])
    assert rp.tree.total == pytest.approx(5 + 0.5 + 1 + 1 + 5 + 5)


def test_update_priorities_changes_sampling_probabilities() -> None:
    rp = make_replay(capacity=4, batch_size=20, seed=3)
    rp.add(make_batch(0, 4))
    rp.update_priorities(np.arange(4), np.arange(4), np.array([1.0, 1.0, 1.0, 97.0]))  # P(3) = 0.97
    counts = np.bincount(rp.sample(50).indices.ravel(), minlength=4)
    n = counts.sum()  # 1000 draws
    assert counts[3] / n == pytest.approx(0.97, abs=4 * np.sqrt(0.97 * 0.03 / n))
    rp.update_priorities(np.arange(4), np.arange(4), np.array([97.0, 1.0, 1.0, 1.0]))
    counts = np.bincount(rp.sample(50).indices.ravel(), minlength=4)
    assert counts[0] / n == pytest.approx(0.97, abs=4 * np.sqrt(0.97 * 0.03 / n))


def test_stale_updates_for_overwritten_slots_are_dropped_and_counted() -> None:
    rp = make_replay(capacity=4)
    rp.add(make_batch(0, 4))
    idx, gen = np.array([0, 1, 2]), rp.generation[[0, 1, 2]].copy()  # as a sampled batch would carry them
    rp.add(make_batch(4, 2))  # overwrites slots 0 and 1 (new generations 4, 5)
    applied = rp.update_priorities(idx, gen, np.array([3.0, 3.0, 3.0]))
    assert applied == 1
    assert rp.stale_updates == 2
    np.testing.assert_allclose(rp.tree.get(np.arange(4)), [1.0, 1.0, 3.0, 1.0])
    assert rp.stats()["stale_updates"] == 2


def test_update_priorities_accepts_k_by_b_arrays() -> None:
    rp = make_replay(capacity=8, batch_size=2)
    rp.add(make_batch(0, 8))
    idx = np.array([[0, 1], [2, 3]])
    assert rp.update_priorities(idx, idx.copy(), np.array([[2.0, 3.0], [4.0, 5.0]])) == 4
    np.testing.assert_allclose(rp.tree.get(np.arange(4)), [2.0, 3.0, 4.0, 5.0])


def test_non_finite_or_zero_priorities_are_not_applied() -> None:
    rp = make_replay(capacity=4)
    rp.add(make_batch(0, 4))
    applied = rp.update_priorities(np.arange(4), np.arange(4), np.array([np.nan, 0.0, np.inf, 2.0]))
    assert applied == 1
    np.testing.assert_allclose(rp.tree.get(np.arange(4)), [1.0, 1.0, 1.0, 2.0])


def test_importance_weights_match_hand_computation() -> None:
    # capacity 4 with priorities [1, 2, 3, 4]: P = [.1, .2, .3, .4], N = 4, beta = 0.5 (beta0=0.5, t/T = 0).
    rp = make_replay(capacity=4, batch_size=4, beta0=0.5, total_env_steps=10**9)
    rp.add(make_batch(0, 4))
    rp.update_priorities(np.arange(4), np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    assert rp.beta == pytest.approx(0.5, abs=1e-6)
    s = rp.sample(1)
    # Stratified over 4 slices of 10: [0,2.5) -> 0 or 1, [2.5,5) -> 1 or 2, [5,7.5) -> 2, [7.5,10) -> 3.
    w_by_slot = {0: (4 * 0.1) ** -0.5, 1: (4 * 0.2) ** -0.5, 2: (4 * 0.3) ** -0.5, 3: (4 * 0.4) ** -0.5}
    raw = np.array([w_by_slot[i] for i in s.indices[0]])
    np.testing.assert_allclose(s.weights[0], raw / raw.max(), rtol=1e-6)
    assert s.weights.dtype == np.float32
    # Force a batch that contains slot 0 (the rarest) to check the normalisation explicitly.
    rp2 = make_replay(capacity=4, batch_size=4, beta0=0.5, total_env_steps=10**9, seed=0)
    rp2.add(make_batch(0, 4))
    rp2.update_priorities(np.arange(4), np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    for _ in range(100):
        s = rp2.sample(1)
        if s.indices[0, 0] == 0:
            break
    assert s.indices[0, 0] == 0
    # slot 0 has the largest raw weight (0.4^-0.5 = 1.5811), so its weight is 1.
    assert s.weights[0, 0] == pytest.approx(1.0)
    for i, w in zip(s.indices[0], s.weights[0]):
        assert w == pytest.approx(((4 * (i + 1) / 10) ** -0.5) / (0.4 ** -0.5), rel=1e-6)


def test_beta_anneals_from_beta0_to_one_with_inserts() -> None:
    rp = make_replay(capacity=100, beta0=0.4, total_env_steps=100)
    assert rp.beta == pytest.approx(0.4)
    rp.add(make_batch(0, 25))
    assert rp.beta == pytest.approx(0.4 + 0.25 * 0.6)  # 0.55
    rp.add(make_batch(25, 25))
    assert rp.beta == pytest.approx(0.7)
    rp.add(make_batch(50, 50))
    assert rp.beta == pytest.approx(1.0)
    rp.add(make_batch(100, 50))  # past the budget: stays at 1
    assert rp.beta == pytest.approx(1.0)


def test_uniform_mode_weights_are_one_and_priorities_ignored() -> None:
    rp = make_replay(capacity=8, batch_size=16, prioritized=False, seed=2)
    rp.add(make_batch(0, 5))
    s = rp.sample(4)
    np.testing.assert_array_equal(s.weights, np.ones((4, 16), np.float32))
    assert s.indices.min() >= 0 and s.indices.max() < 5  # only filled slots
    assert rp.update_priorities(np.array([0]), np.array([0]), np.array([9.0])) == 0
    counts = np.bincount(rp.sample(200).indices.ravel(), minlength=5)  # 3200 draws, p = 0.2
    sigma = np.sqrt(3200 * 0.2 * 0.8)
    assert np.all(np.abs(counts - 640) <= 4 * sigma)


def test_stats_report_counters() -> None:
    rp = make_replay(capacity=4, batch_size=2)
    rp.add(make_batch(0, 6))
    rp.sample(2)
    st = rp.stats()
    assert st["size"] == 4 and st["capacity"] == 4 and st["inserted"] == 6 and st["sampled"] == 4
    assert st["priority_sum"] == pytest.approx(4.0)


# --- rate limiter -------------------------------------------------------------------------


def test_limiter_cannot_sample_before_min_size() -> None:
    lim = RateLimiter(ratio=1.0, min_size=10, tolerance=5.0)
    lim.inserts = 9
    assert not lim.can_sample(1)
    assert lim.can_insert()
    lim.inserts = 10
    assert lim.can_sample(1)


def test_limiter_blocks_sampling_when_learner_ahead() -> None:
    # lead = updates - ratio * (inserts - min_size) = updates - 0.5 * (30 - 10) = updates - 10
    lim = RateLimiter(ratio=0.5, min_size=10, tolerance=4.0)
    lim.inserts = 30
    lim.updates = 12  # lead 2; 2 + 2 <= 4 -> ok, 2 + 3 > 4 -> wait
    assert lim.can_sample(2)
    assert not lim.can_sample(3)
    lim.updates = 14  # lead 4: even one batch would pass the tolerance
    assert not lim.can_sample(1)
    assert lim.can_insert()


def test_limiter_blocks_inserts_when_learner_lags() -> None:
    lim = RateLimiter(ratio=0.5, min_size=10, tolerance=4.0)
    lim.inserts = 30  # target updates = 10
    lim.updates = 6  # lead -4 == -tolerance: still may insert
    assert lim.can_insert()
    lim.updates = 5  # lead -5 < -4: inserts wait
    assert not lim.can_insert()
    assert lim.can_sample(4)


def test_limiter_inserts_always_allowed_below_min_size() -> None:
    lim = RateLimiter(ratio=100.0, min_size=10, tolerance=1.0)
    lim.inserts = 9
    assert lim.can_insert()


@pytest.mark.parametrize("ratio", [0.25, 1.0, 4.0])
@pytest.mark.parametrize("k, tolerance", [(1, 1.0), (4, 4.0), (4, 6.0), (2, 200.0)])
def test_limiter_never_deadlocks_when_tolerance_covers_a_call(ratio: float, k: int, tolerance: float) -> None:
    min_size = 20
    for inserts in range(0, 200, 3):
        for updates in range(0, 400, 1):
            lim = RateLimiter(ratio, min_size, tolerance)
            lim.inserts, lim.updates = inserts, updates
            assert lim.can_insert() or lim.can_sample(k), (inserts, updates)


def test_limiter_can_deadlock_when_tolerance_is_too_small() -> None:
    # The precondition matters: tolerance 1 with 4 batches per call leaves a gap where neither side moves.
    lim = RateLimiter(ratio=1.0, min_size=0, tolerance=1.0)
    lim.inserts, lim.updates = 10, 8  # lead -2: inserts wait; -2 + 4 = 2 > 1: samples wait
    assert not lim.can_insert() and not lim.can_sample(4)


def test_limiter_simulated_run_keeps_ratio_within_tolerance() -> None:
    rng = np.random.default_rng(0)
    ratio, min_size, tol, k = 0.5, 50, 8.0, 4
    lim = RateLimiter(ratio, min_size, tol)
    for _ in range(5000):
        ins, smp = lim.can_insert(), lim.can_sample(k)
        assert ins or smp
        if ins and (not smp or rng.random() < 0.5):
            lim.inserts += int(rng.integers(1, 5))
        else:
            lim.updates += k
        if lim.inserts >= min_size:
            lead = lim.updates - ratio * (lim.inserts - min_size)
            assert -tol - 4 * ratio <= lead <= tol
    assert lim.updates > 0


# --- max priority: the largest one held now ---------------------------------------------------


def test_new_items_enter_at_the_max_of_the_live_priorities_once_an_outlier_is_lowered() -> None:
    rp = make_replay(capacity=8)
    rp.add(make_batch(0, 4))
    rp.update_priorities(np.arange(4), np.arange(4), np.array([500.0, 2.0, 3.0, 0.5]))  # one early outlier
    assert rp.max_priority == 500.0
    rp.update_priorities(np.array([0]), np.array([0]), np.array([0.1]))  # relearned: its TD error is small now
    assert rp.max_priority == 3.0
    rp.add(make_batch(4, 2))
    np.testing.assert_allclose(rp.tree.get(np.arange(6)), [0.1, 2.0, 3.0, 0.5, 3.0, 3.0])
    assert rp.stats()["priority_max"] == 3.0


def test_an_overwritten_outlier_no_longer_sets_the_priority_of_new_items() -> None:
    rp = make_replay(capacity=4)
    rp.add(make_batch(0, 4))
    rp.update_priorities(np.arange(4), np.arange(4), np.array([500.0, 2.0, 3.0, 0.5]))
    rp.add(make_batch(4, 1))  # overwrites slot 0, the outlier: it enters at the max of the others
    np.testing.assert_allclose(rp.tree.get(np.arange(4)), [3.0, 2.0, 3.0, 0.5])
    assert rp.max_priority == 3.0
    rp.add(make_batch(5, 4))  # the whole ring overwritten at once: nothing live is left to take the max of
    np.testing.assert_allclose(rp.tree.get(np.arange(4)), 1.0)


def test_max_priority_matches_a_brute_force_model_over_random_operations() -> None:
    """Seeded random adds, samples and priority updates (stale, zero, NaN and duplicate ones included)."""
    rng = np.random.default_rng(0)
    capacity = 13
    rp = make_replay(capacity=capacity, batch_size=3, tolerance=1e9)
    model = np.zeros(capacity)  # the priority of each slot, kept by hand
    inserted = 0
    for step in range(600):
        if step % 3 == 0 or inserted == 0:
            n = int(rng.integers(1, 2 * capacity))
            kept = min(n, capacity)
            slots = (inserted + (n - kept) + np.arange(kept)) % capacity
            survivors = np.setdiff1d(np.arange(min(inserted, capacity)), slots)
            live_max = model[survivors].max() if survivors.size and model[survivors].max() > 0 else 1.0
            rp.add(make_batch(inserted, n))
            model[slots] = live_max
            inserted += n
        else:
            s = rp.sample(2)
            if rng.random() < 0.3:
                rp.add(make_batch(inserted, 2))  # makes some of the sampled slots stale
                slots = np.arange(inserted, inserted + 2) % capacity
                survivors = np.setdiff1d(np.arange(min(inserted, capacity)), slots)
                model[slots] = model[survivors].max() if survivors.size and model[survivors].max() > 0 else 1.0
                inserted += 2
            prios = rng.exponential(1.0, s.indices.shape) * rng.choice([1.0, 1.0, 1.0, 100.0, 0.01])
            prios.flat[rng.integers(0, prios.size)] = rng.choice([np.nan, 0.0, 1.0])
            rp.update_priorities(s.indices, s.generations, prios)
            for i, g, p in zip(s.indices.ravel(), s.generations.ravel(), prios.ravel()):
                if rp.generation[i] == g and np.isfinite(p) and p > 0:
                    model[i] = p
        np.testing.assert_array_equal(rp.tree.get(np.arange(capacity)), model)
        assert rp.max_priority == (model.max() if model.max() > 0 else 1.0)


def test_limiter_set_ratio_keeps_the_lead_and_applies_the_new_ratio_to_later_inserts() -> None:
    lim = RateLimiter(ratio=0.5, min_size=10, tolerance=4.0)
    lim.inserts, lim.updates = 30, 12  # target 0.5 * 20 = 10: lead 2
    lim.set_ratio(2.0)  # applied to all 20 inserts, the target would jump to 40 (lead -28)
    assert lim._lead() == 2.0 and lim.offset == (0.5 - 2.0) * 20
    lim.inserts += 5  # 2.0 per insert from here: target 10 + 10
    assert lim._lead() == 12 - 20


def test_set_total_env_steps_moves_the_rest_of_the_beta_schedule_without_a_jump() -> None:
    rp = make_replay(capacity=100, beta0=0.4, total_env_steps=100)
    rp.add(make_batch(0, 50))
    assert rp.beta == pytest.approx(0.7)
    rp.set_total_env_steps(250)  # the other half of the annealing over the 200 steps left
    assert rp.beta == pytest.approx(0.7) and (rp.beta_anneal_start, rp.beta_anneal_done) == (50, 0.5)
    rp.add(make_batch(50, 100))
    assert rp.beta == pytest.approx(0.85)
    rp.set_total_env_steps(100)  # a budget already spent: beta is 1 from here
    assert rp.beta == 1.0
