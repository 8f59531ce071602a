"""The replay's observation rows: one array, or a float32 row kept as uint8 and float32 columns. No Ray."""

from __future__ import annotations

import numpy as np

from a2cper_dist.nn.features import byte_spans, obs_dtype


class SplitRows:
    """``[capacity, F]`` float32 rows stored as two arrays: the columns of ``spans`` as ``uint8`` (a Dict's image
    and small categorical parts), the rest as ``float32`` (its real-valued parts).

    Reads and writes take and give whole float32 rows, as one ``[capacity, F]`` array would: ``rows[idx]``
    (``idx`` an index array of any shape, or a slice) and ``rows[slots] = values``. A written value in a
    ``uint8`` column must be an integer in [0, 255] (an image's value, or a categorical part's embedding row,
    which ``runtime/envs.ObsEncoder`` gives): it is stored as it is, not rounded or checked.
    """

    def __init__(self, capacity: int, num_features: int, spans: tuple[tuple[int, int], ...]) -> None:
        self.spans = spans
        self.real_spans = _complement(spans, int(num_features))
        self.bytes = np.zeros((capacity, sum(b - a for a, b in spans)), np.uint8)
        self.reals = np.zeros((capacity, sum(b - a for a, b in self.real_spans)), np.float32)
        self.shape = (capacity, int(num_features))
        self.dtype = np.dtype(np.float32)

    @property
    def nbytes(self) -> int:
        return self.bytes.nbytes + self.reals.nbytes

    def __len__(self) -> int:
        return self.shape[0]

    def _columns(self):
        """(row span, column span in ``bytes`` or ``reals``, which of the two) for each span."""
        for spans, which in ((self.spans, 0), (self.real_spans, 1)):
            at = 0
            for a, b in spans:
                yield (a, b), (at, at + b - a), which
                at += b - a

    def __getitem__(self, idx) -> np.ndarray:
        got = (self.bytes[idx], self.reals[idx])  # one gather of each array's rows
        out = np.empty((*got[0].shape[:-1], self.shape[1]), np.float32)
        for (a, b), (c, d), which in self._columns():
            out[..., a:b] = got[which][..., c:d]
        return out

    def __setitem__(self, slots, values: np.ndarray) -> None:
        values = np.asarray(values)
        stores = (self.bytes, self.reals)
        for (a, b), (c, d), which in self._columns():
            stores[which][slots, c:d] = values[..., a:b]


def _complement(spans: tuple[tuple[int, int], ...], width: int) -> tuple[tuple[int, int], ...]:
    edges = [0, *(x for span in spans for x in span), width]
    return tuple((a, b) for a, b in zip(edges[::2], edges[1::2]) if b > a)


Rows = np.ndarray | SplitRows


SPLIT = "split"
"""What a replay snapshot calls ``SplitRows`` where it names an array's dtype (``rows_kind``)."""


def rows_kind(num_features: int) -> str:
    """How the replay stores this observation's rows: ``split`` (``SplitRows``), ``uint8`` or ``float32``."""
    return SPLIT if byte_spans(num_features) else np.dtype(obs_dtype(num_features)).name


def make_rows(capacity: int, num_features: int, obs_type: type | None = None) -> Rows:
    """``capacity`` zeroed rows for this observation: a ``SplitRows`` where its float32 row has ``uint8`` columns
    (``features.byte_spans``), else one array of ``features.obs_dtype``; ``obs_type`` makes it one array of
    that dtype whatever the observation is."""
    if obs_type is None and byte_spans(num_features):
        return SplitRows(capacity, num_features, byte_spans(num_features))
    return np.zeros((capacity, int(num_features)), obs_type or obs_dtype(num_features))
