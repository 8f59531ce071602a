"""The replay's observation rows: one array, or a float32 row with uint8 columns kept packed, as such rows travel
(worker to replay, replay to learner). No Ray, no torch."""

from __future__ import annotations

import numpy as np

from a2cper_dist.nn.features import byte_spans, obs_dtype


class Packing:
    """How a float32 row with ``uint8`` columns (``features.byte_spans``) travels as bytes: its ``uint8`` columns,
    then its real columns' float32 values as little-endian bytes, ``width = bytes + 4 * reals`` ``uint8`` a row.

    The worker pushes such rows packed and the replay hands them to the learner packed, which unpacks them
    (``runtime/learner.py``): a quarter of the float32 rows' bytes on the wire for the image columns.
    """

    def __init__(self, num_features: int, spans: tuple[tuple[int, int], ...]) -> None:
        self.num_features = int(num_features)
        self.spans = spans
        self.real_spans = _complement(spans, self.num_features)
        self.num_bytes = sum(b - a for a, b in spans)
        self.num_reals = self.num_features - self.num_bytes
        self.width = self.num_bytes + 4 * self.num_reals

    def columns(self):
        """(row span, column span among the bytes or the reals, 0 for the bytes and 1 for the reals), each span."""
        for spans, which in ((self.spans, 0), (self.real_spans, 1)):
            at = 0
            for a, b in spans:
                yield (a, b), (at, at + b - a), which
                at += b - a

    def pack(self, rows: np.ndarray) -> np.ndarray:
        """[..., F] float32 rows -> [..., width] uint8."""
        return self.join(*self.split(rows))

    def split(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[..., F] float32 rows, or [..., width] packed ones -> ([..., bytes] uint8, [..., reals] float32)."""
        if rows.dtype == np.uint8 and rows.shape[-1] == self.width:
            reals = np.ascontiguousarray(rows[..., self.num_bytes:]).view("<f4").astype(np.float32, copy=False)
            return rows[..., :self.num_bytes], reals
        if rows.shape[-1] != self.num_features:
            raise ValueError(f"rows of {rows.shape[-1]} values are neither {self.num_features} features nor "
                             f"{self.width} packed bytes")
        parts: tuple[list[np.ndarray], list[np.ndarray]] = ([], [])
        for (a, b), _, which in self.columns():
            parts[which].append(rows[..., a:b])
        return (np.concatenate(parts[0], -1).astype(np.uint8),
                np.concatenate(parts[1], -1).astype(np.float32, copy=False))

    def join(self, byte_cols: np.ndarray, reals: np.ndarray) -> np.ndarray:
        """([..., bytes] uint8, [..., reals] float32) -> [..., width] uint8 packed rows."""
        return np.concatenate([byte_cols, np.ascontiguousarray(reals, "<f4").view(np.uint8)], -1)

    def unpack(self, packed: np.ndarray) -> np.ndarray:
        """[..., width] uint8 packed rows -> [..., F] float32, the rows that were packed, to the bit."""
        got = self.split(packed)
        out = np.empty((*packed.shape[:-1], self.num_features), np.float32)
        for (a, b), (c, d), which in self.columns():
            out[..., a:b] = got[which][..., c:d]
        return out


def packing(num_features: int) -> Packing | None:
    """The ``Packing`` of this observation's rows, or None where they travel as they are (``features.byte_spans``)."""
    spans = byte_spans(num_features)
    return Packing(num_features, spans) if spans else None


class PackedRows:
    """``[capacity, F]`` float32 rows stored packed (``Packing``): the columns of ``spans`` as ``uint8`` (a Dict's
    image and small categorical parts), then the rest's float32 bytes (its real-valued parts), in one ``uint8``
    array, ``data``.

    ``rows[idx]`` (``idx`` an index array of any shape, or a slice) gives whole float32 rows, as one
    ``[capacity, F]`` array would, and ``packed(idx)`` the same rows packed (one gather); ``rows[slots] = values``
    takes float32 rows or packed ones. A value in a ``uint8`` column must be an integer in [0, 255] (an image's
    value, or a categorical part's embedding row, which ``runtime/envs.ObsEncoder`` gives): it is stored as it
    is, not rounded or checked.
    """

    def __init__(self, capacity: int, num_features: int, spans: tuple[tuple[int, int], ...]) -> None:
        self.packing = Packing(num_features, spans)
        self.data = np.zeros((capacity, self.packing.width), np.uint8)
        self.shape = (capacity, int(num_features))
        self.dtype = np.dtype(np.float32)

    @property
    def nbytes(self) -> int:
        return self.data.nbytes

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, idx) -> np.ndarray:
        return self.packing.unpack(self.data[idx])

    def packed(self, idx) -> np.ndarray:
        """The rows at ``idx`` packed: [..., ``packing.width``] uint8."""
        return self.data[idx]

    def __setitem__(self, slots, values: np.ndarray) -> None:
        values = np.asarray(values)
        self.data[slots] = values if values.dtype == np.uint8 and values.shape[-1] == self.packing.width \
            else self.packing.pack(values)


def _complement(spans: tuple[tuple[int, int], ...], width: int) -> tuple[tuple[int, int], ...]:
    edges = [0, *(x for span in spans for x in span), width]
    return tuple((a, b) for a, b in zip(edges[::2], edges[1::2]) if b > a)


Rows = np.ndarray | PackedRows


PACKED = "packed"
"""What a replay snapshot calls ``PackedRows`` where it names an array's dtype (``rows_kind``)."""


def rows_kind(num_features: int) -> str:
    """How the replay stores this observation's rows: ``packed`` (``PackedRows``), ``uint8`` or ``float32``."""
    return PACKED if byte_spans(num_features) else np.dtype(obs_dtype(num_features)).name


def make_rows(capacity: int, num_features: int, obs_type: type | None = None) -> Rows:
    """``capacity`` zeroed rows for this observation: a ``PackedRows`` where its float32 row has ``uint8`` columns
    (``features.byte_spans``), else one array of ``features.obs_dtype``; ``obs_type`` makes it one array of
    that dtype whatever the observation is."""
    if obs_type is None and byte_spans(num_features):
        return PackedRows(capacity, num_features, byte_spans(num_features))
    return np.zeros((capacity, int(num_features)), obs_type or obs_dtype(num_features))
