"""How many features an observation encodes to, and whether they are categorical (no torch: envs use it)."""

from __future__ import annotations


class Features(int):
    """A feature count that also says the features are categorical: ``cardinalities[k]`` values for feature k.

    What ``runtime/envs.ObsEncoder`` gives for a ``Discrete`` (one feature) or ``MultiDiscrete``
    (one per component) observation. Feature k then holds ``offsets[k] + value``, its value's row
    in one embedding table of ``sum(cardinalities)`` rows, as a float32 (exact below 2^24). It is
    an ``int`` everywhere else (array shapes, checkpoints, the wire).
    """

    cardinalities: tuple[int, ...]

    def __new__(cls, count: int, cardinalities: tuple[int, ...] = ()) -> Features:
        self = super().__new__(cls, count)
        if cardinalities and len(cardinalities) != count:
            raise ValueError(f"{len(cardinalities)} cardinalities for {count} features")
        self.cardinalities = tuple(int(n) for n in cardinalities)
        return self

    def __reduce__(self):
        return Features, (int(self), self.cardinalities)


def cardinalities(num_features: int) -> tuple[int, ...]:
    """The cardinalities of categorical features (``Features``), or () for real-valued ones."""
    return getattr(num_features, "cardinalities", ())
