"""A sum-tree over ``capacity`` leaves, updated and searched in batches with numpy.

Node 1 is the root; node i has children 2i and 2i+1; leaves start at ``size``
(the capacity rounded up to a power of two). No Python loop runs per item:
updates and searches loop over the tree's levels only. A max-tree over the same
leaves is kept alongside (``maxes``, updated in the same loop), so the largest
leaf is O(1) to read and stays exact when a large leaf is lowered or overwritten.
"""

from __future__ import annotations

import numpy as np


class SumTree:
    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.size = 1 << max(0, (capacity - 1).bit_length())
        self.depth = self.size.bit_length() - 1
        self.nodes = np.zeros(2 * self.size, dtype=np.float64)
        self.maxes = np.zeros(2 * self.size, dtype=np.float64)

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    @property
    def max(self) -> float:
        """The largest leaf (0.0 when every leaf is 0)."""
        return float(self.maxes[1])

    def max_of(self, start: int, count: int) -> float:
        """The largest of the ``count`` leaves from ``start`` on, wrapping past the last leaf to the first.

        O(log n) scalar steps (a range query on the max-tree); 0.0 when ``count`` is 0.
        """
        if not 0 <= count <= self.capacity:
            raise ValueError(f"count must be in [0, {self.capacity}], got {count}")
        start %= self.capacity
        end = start + count
        if end > self.capacity:
            return max(self._max_range(start, self.capacity), self._max_range(0, end - self.capacity))
        return self._max_range(start, end)

    def _max_range(self, lo: int, hi: int) -> float:
        best, lo, hi = 0.0, lo + self.size, hi + self.size
        while lo < hi:
            if lo & 1:
                best = max(best, self.maxes[lo])
                lo += 1
            if hi & 1:
                hi -= 1
                best = max(best, self.maxes[hi])
            lo >>= 1
            hi >>= 1
        return float(best)

    def get(self, indices: np.ndarray) -> np.ndarray:
        return self.nodes[np.asarray(indices) + self.size]

    def update(self, indices: np.ndarray, values: np.ndarray) -> None:
        """Sets leaves ``indices`` to ``values`` (the last write wins on duplicates)."""
        indices = np.asarray(indices, dtype=np.int64)
        values = np.asarray(values, dtype=np.float64)
        if indices.size == 0:
            return
        if np.any(values < 0) or not np.all(np.isfinite(values)):
            raise ValueError("sum-tree values must be finite and >= 0")
        if indices.min() < 0 or indices.max() >= self.capacity:
            raise IndexError(f"sum-tree indices must be in [0, {self.capacity})")
        # NumPy does not promise which of repeated indices a fancy assignment keeps: keep the last.
        _, last_from_end = np.unique(indices[::-1], return_index=True)
        keep = indices.size - 1 - last_from_end
        nodes = self.size + indices[keep]
        self.nodes[nodes] = values[keep]
        self.maxes[nodes] = values[keep]
        # Row p of these views is (node 2p, node 2p+1): one gather reads both children of every parent.
        sum_pairs, max_pairs = self.nodes.reshape(-1, 2), self.maxes.reshape(-1, 2)
        # Parents may repeat within a level; each repeat writes the same sum and max, so no unique() is needed.
        for _ in range(self.depth):
            nodes >>= 1
            children = sum_pairs[nodes]
            self.nodes[nodes] = children[:, 0] + children[:, 1]
            children = max_pairs[nodes]
            self.maxes[nodes] = np.maximum(children[:, 0], children[:, 1])

    def find(self, targets: np.ndarray) -> np.ndarray:
        """Leaf index i for each target u with ``prefix(i) <= u < prefix(i + 1)``.

        Args:
            targets: [B] values in [0, total).
        Returns:
            [B] int64 leaf indices.
        """
        u = np.asarray(targets, dtype=np.float64).copy()
        idx = np.ones(u.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = 2 * idx
            left_sum = self.nodes[left]
            go_right = u >= left_sum
            u -= left_sum * go_right
            idx = left + go_right
        leaves = idx - self.size
        # Float round-off can step past the last non-zero leaf; walk back to one with mass.
        bad = self.nodes[idx] <= 0
        if np.any(bad):
            nonzero = np.flatnonzero(self.nodes[self.size : self.size + self.capacity] > 0)
            pos = np.searchsorted(nonzero, leaves[bad], side="right") - 1
            leaves[bad] = nonzero[np.clip(pos, 0, len(nonzero) - 1)]
        return leaves

    def sample(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """Stratified proportional sampling: one draw from each of B equal slices of the total."""
        total = self.total
        if total <= 0:
            raise ValueError("cannot sample from an empty sum-tree")
        bounds = (np.arange(batch_size) + rng.random(batch_size)) * (total / batch_size)
        return self.find(np.minimum(bounds, np.nextafter(total, 0)))
