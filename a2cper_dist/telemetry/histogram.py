"""A fixed-bucket histogram as plain numbers, so actors can ship it in their stats. No Prometheus."""

from __future__ import annotations

import numpy as np

UPDATE_SECONDS_BUCKETS = (0.0005, 0.001, 0.002, 0.003, 0.005, 0.0075, 0.01, 0.02, 0.05, 0.1, 0.5)
RETURN_BUCKETS = (-1000, -500, -200, -150, -110, -100, -50, 0, 10, 25, 50, 100, 200, 300, 400, 475, 500, 1000)


class Histogram:
    """Counts per bucket ``value <= bound`` (non-cumulative), plus +Inf, sum and count."""

    def __init__(self, bounds: tuple[float, ...]) -> None:
        self.bounds = np.asarray(bounds, dtype=np.float64)
        self.counts = np.zeros(len(bounds) + 1, dtype=np.int64)
        self.sum = 0.0

    @property
    def count(self) -> int:
        return int(self.counts.sum())

    def observe(self, values) -> None:
        v = np.atleast_1d(np.asarray(values, dtype=np.float64))
        np.add.at(self.counts, np.searchsorted(self.bounds, v, side="left"), 1)
        self.sum += float(v.sum())

    def cumulative(self) -> list[tuple[str, int]]:
        """Prometheus-style ``(le, cumulative count)`` pairs, ending with ``+Inf``."""
        cum = np.cumsum(self.counts)
        return [(repr(float(b)), int(c)) for b, c in zip(self.bounds, cum[:-1])] + [("+Inf", int(cum[-1]))]

    def to_dict(self) -> dict:
        return {"bounds": self.bounds.tolist(), "counts": self.counts.tolist(), "sum": self.sum}

    @classmethod
    def from_dict(cls, d: dict) -> Histogram:
        h = cls(tuple(d["bounds"]))
        h.counts = np.asarray(d["counts"], dtype=np.int64)
        h.sum = float(d["sum"])
        return h
