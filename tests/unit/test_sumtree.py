"""SumTree: totals, prefix-sum search, batched updates, sampling proportions."""

from __future__ import annotations

import numpy as np
import pytest

from a2cper_dist.replay.sumtree import SumTree


def assert_consistent(tree: SumTree) -> None:
    """Every internal node equals the sum of its two children."""
    for i in range(1, tree.size):
        assert tree.nodes[i] == pytest.approx(tree.nodes[2 * i] + tree.nodes[2 * i + 1], abs=1e-12), i


def test_total_after_updates() -> None:
    tree = SumTree(4)
    assert tree.total == 0.0
    tree.update(np.array([0, 1, 2, 3]), np.array([1.0, 2.0, 3.0, 4.0]))
    assert tree.total == pytest.approx(10.0)
    tree.update(np.array([2]), np.array([0.5]))  # 1 + 2 + 0.5 + 4
    assert tree.total == pytest.approx(7.5)
    tree.update(np.array([0, 3]), np.array([0.0, 10.0]))  # 0 + 2 + 0.5 + 10
    assert tree.total == pytest.approx(12.5)
    np.testing.assert_allclose(tree.get(np.arange(4)), [0.0, 2.0, 0.5, 10.0])
    assert_consistent(tree)


def test_empty_update_is_a_no_op() -> None:
    tree = SumTree(4)
    tree.update(np.array([1]), np.array([3.0]))
    tree.update(np.array([], dtype=np.int64), np.array([]))
    assert tree.total == pytest.approx(3.0)


@pytest.mark.parametrize(
    "u, leaf",
    # leaves [1, 2, 3, 4]: prefix boundaries 0 | 1 | 3 | 6 | 10
    [(0.0, 0), (0.999, 0), (1.0, 1), (2.9, 1), (2.999999, 1), (3.0, 2), (5.99, 2), (6.0, 3), (9.99, 3)],
)
def test_find_prefix_sum_boundaries(u: float, leaf: int) -> None:
    tree = SumTree(4)
    tree.update(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    assert tree.find(np.array([u]))[0] == leaf


def test_find_is_batched() -> None:
    tree = SumTree(4)
    tree.update(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0]))
    out = tree.find(np.array([0.0, 0.999, 1.0, 2.9, 3.0, 6.0, 9.99]))
    np.testing.assert_array_equal(out, [0, 0, 1, 1, 2, 3, 3])
    assert out.dtype == np.int64


def test_duplicate_indices_last_write_wins_and_parents_consistent() -> None:
    tree = SumTree(8)
    tree.update(np.arange(8), np.ones(8))
    tree.update(np.array([3, 5, 3, 3, 5]), np.array([7.0, 2.0, 9.0, 0.25, 4.0]))
    np.testing.assert_allclose(tree.get(np.arange(8)), [1, 1, 1, 0.25, 1, 4.0, 1, 1])
    # 6 leaves of 1 + 0.25 + 4
    assert tree.total == pytest.approx(10.25)
    assert_consistent(tree)


def test_many_random_batched_updates_keep_tree_consistent() -> None:
    rng = np.random.default_rng(0)
    tree = SumTree(37)
    expected = np.zeros(37)
    for _ in range(50):
        idx = rng.integers(0, 37, size=rng.integers(1, 20))
        val = rng.random(idx.size) * 5
        tree.update(idx, val)
        for i, v in zip(idx, val):  # sequential reference: last write wins
            expected[i] = v
    np.testing.assert_allclose(tree.get(np.arange(37)), expected)
    assert tree.total == pytest.approx(expected.sum())
    assert_consistent(tree)


@pytest.mark.parametrize("capacity, size", [(1, 1), (2, 2), (3, 4), (5, 8), (8, 8), (9, 16)])
def test_non_power_of_two_capacity(capacity: int, size: int) -> None:
    tree = SumTree(capacity)
    assert tree.size == size
    values = np.arange(1, capacity + 1, dtype=np.float64)  # 1, 2, ..., capacity
    tree.update(np.arange(capacity), values)
    assert tree.total == pytest.approx(capacity * (capacity + 1) / 2)
    # Searching at each leaf's left edge and just before its right edge finds it.
    left_edges = np.concatenate([[0.0], np.cumsum(values)[:-1]])
    np.testing.assert_array_equal(tree.find(left_edges), np.arange(capacity))
    np.testing.assert_array_equal(tree.find(left_edges + values - 1e-6), np.arange(capacity))
    assert_consistent(tree)


def test_capacity_five_search_never_returns_padding_leaf() -> None:
    tree = SumTree(5)
    tree.update(np.arange(5), np.array([1.0, 1.0, 1.0, 1.0, 1.0]))
    # Targets at and (by round-off) past the total must land on a real leaf.
    out = tree.find(np.array([4.5, 4.999999999, 5.0, 5.0 + 1e-9]))
    assert np.all(out < 5)
    assert out[0] == 4 and out[1] == 4


def test_zero_priority_leaves_never_sampled() -> None:
    tree = SumTree(6)
    tree.update(np.arange(6), np.array([0.0, 3.0, 0.0, 0.0, 1.0, 0.0]))
    # Exact boundaries: the prefix sum jumps over zero leaves.
    np.testing.assert_array_equal(tree.find(np.array([0.0, 2.999, 3.0, 3.999])), [1, 1, 4, 4])
    rng = np.random.default_rng(1)
    draws = np.concatenate([tree.sample(64, rng) for _ in range(200)])
    assert set(np.unique(draws).tolist()) == {1, 4}


def test_zero_leaf_at_the_end_not_returned_at_total() -> None:
    tree = SumTree(4)
    tree.update(np.arange(4), np.array([2.0, 1.0, 0.0, 0.0]))
    # u == total is outside [0, total) but round-off can produce it: must not land on a zero leaf.
    assert tree.find(np.array([3.0]))[0] == 1


def test_sample_proportions_within_statistical_bound() -> None:
    p = np.array([1.0, 2.0, 3.0, 4.0, 0.0, 10.0])
    tree = SumTree(6)
    tree.update(np.arange(6), p)
    rng = np.random.default_rng(12345)
    n_calls, batch = 2000, 32
    draws = np.concatenate([tree.sample(batch, rng) for _ in range(n_calls)])
    n = draws.size
    counts = np.bincount(draws, minlength=6)
    probs = p / p.sum()  # 0.05, 0.1, 0.15, 0.2, 0, 0.5
    assert counts[4] == 0
    # 4-sigma binomial bound per leaf (stratified sampling has lower variance than this).
    for i in range(6):
        sigma = np.sqrt(n * probs[i] * (1 - probs[i]))
        assert abs(counts[i] - n * probs[i]) <= 4 * sigma + 1e-9, (i, counts[i], n * probs[i])
    # And they are not trivially off: leaf 5 got about half of the draws.
    assert counts[5] / n == pytest.approx(0.5, abs=0.01)


def test_sample_is_stratified_one_draw_per_slice() -> None:
    tree = SumTree(4)
    tree.update(np.arange(4), np.array([1.0, 1.0, 1.0, 1.0]))
    rng = np.random.default_rng(0)
    # With 4 equal leaves and 4 strata, stratum k is exactly leaf k.
    for _ in range(20):
        np.testing.assert_array_equal(tree.sample(4, rng), [0, 1, 2, 3])


def test_sample_is_reproducible_with_seed() -> None:
    tree = SumTree(10)
    tree.update(np.arange(10), np.linspace(0.1, 1.0, 10))
    a = tree.sample(16, np.random.default_rng(7))
    b = tree.sample(16, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)


def test_sample_from_empty_tree_raises() -> None:
    with pytest.raises(ValueError):
        SumTree(4).sample(2, np.random.default_rng(0))


@pytest.mark.parametrize("bad", [-1.0, np.nan, np.inf, -np.inf])
def test_rejects_negative_and_non_finite_values(bad: float) -> None:
    tree = SumTree(4)
    tree.update(np.arange(4), np.ones(4))
    with pytest.raises(ValueError):
        tree.update(np.array([0, 2]), np.array([1.0, bad]))
    # A rejected update leaves the tree untouched.
    np.testing.assert_allclose(tree.get(np.arange(4)), np.ones(4))
    assert tree.total == pytest.approx(4.0)


def test_rejects_capacity_below_one() -> None:
    with pytest.raises(ValueError):
        SumTree(0)


# --- the max-tree alongside -----------------------------------------------------------------


def test_max_follows_lowered_and_zeroed_leaves() -> None:
    tree = SumTree(5)
    assert tree.max == 0.0
    tree.update(np.array([0, 1, 2, 3, 4]), np.array([1.0, 100.0, 3.0, 2.0, 0.5]))
    assert tree.max == 100.0
    tree.update(np.array([1]), np.array([0.25]))  # the outlier lowered: the max is the next largest leaf
    assert tree.max == 3.0
    tree.update(np.array([2, 2]), np.array([9.0, 0.0]))  # last write wins here too
    assert tree.max == 2.0
    tree.update(np.arange(5), np.zeros(5))
    assert tree.max == 0.0


@pytest.mark.parametrize("capacity", [1, 6, 37, 64])
def test_max_matches_a_brute_force_max_over_random_batched_updates(capacity: int) -> None:
    rng = np.random.default_rng(capacity)
    tree = SumTree(capacity)
    expected = np.zeros(capacity)
    for _ in range(300):
        idx = rng.integers(0, capacity, size=rng.integers(1, 2 * capacity + 1))
        val = rng.random(idx.size) * rng.choice([0.0, 1.0, 1e3])  # some batches are all zeros or outliers
        tree.update(idx, val)
        for i, v in zip(idx, val):
            expected[i] = v
        assert tree.max == expected.max()
    for i in range(1, tree.size):  # every internal node is the max of its two children
        assert tree.maxes[i] == max(tree.maxes[2 * i], tree.maxes[2 * i + 1]), i


@pytest.mark.parametrize("capacity", [1, 5, 16, 37])
def test_max_of_a_wrapping_range_matches_a_brute_force_max(capacity: int) -> None:
    rng = np.random.default_rng(capacity)
    tree = SumTree(capacity)
    leaves = rng.random(capacity) * 10
    tree.update(np.arange(capacity), leaves)
    for start in range(-capacity, 2 * capacity):
        for count in range(capacity + 1):
            expected = max((leaves[(start + i) % capacity] for i in range(count)), default=0.0)
            assert tree.max_of(start, count) == expected, (start, count)
    with pytest.raises(ValueError):
        tree.max_of(0, capacity + 1)
