"""A sum-tree over ``capacity`` leaves, updated and searched in batches with numpy.

Node 1 is the root; node i has children 2i and 2i+1; leaves start at ``size``
(the capacity rounded up to a power of two). No Python loop runs per item:
updates and searches loop over the tree's levels only.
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

    @property
    def total(self) -> float:
        return float(self.nodes[1])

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
        # Parents may repeat within a level; each repeat writes the same sum, so no unique() is needed.
        for _ in range(self.depth):
            nodes >>= 1
            self.nodes[nodes] = self.nodes[2 * nodes] + self.nodes[2 * nodes + 1]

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
