"""How many features an observation encodes to: real, categorical, an image, or parts (no torch: envs use it)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Image(NamedTuple):
    """An image observation's flat row: ``shape`` (H, W, C), how the row is laid out, and its scale.

    The row holds the env's ``uint8`` values as they come: ``layout`` ``hwc`` (gymnasium's and
    MiniGrid's frames, MinAtar's grids) or ``chw`` (a channels-first frame); the networks read it
    as a float ``value * scale`` (``scale = 1 / high``), so nothing before them keeps a float copy.
    """

    height: int
    width: int
    channels: int
    layout: str = "hwc"
    scale: float = 1.0 / 255.0


class Features(int):
    """A feature count that also says the features are categorical, an image, or made of parts.

    ``cardinalities[k]``: feature k is categorical with that many values. What
    ``runtime/envs.ObsEncoder`` gives for a ``Discrete`` (one feature) or ``MultiDiscrete`` (one
    per component) observation. Feature k then holds ``offsets[k] + value``, its value's row in one
    embedding table of ``sum(cardinalities)`` rows, as a float32 (exact below 2^24).

    ``image``: a rank-3 integer ``Box``; the count is H * W * C and the row is ``uint8``.

    ``parts``: a ``Dict`` or ``Tuple`` observation, one ``Part`` per leaf space (nested spaces are
    flattened in a fixed key order), laid side by side in the row; each part is real or categorical
    as it would be alone. Such a ``Features`` has no cardinalities of its own.

    It is an ``int`` everywhere else (array shapes, checkpoints, the wire).
    """

    cardinalities: tuple[int, ...]
    parts: tuple[Part, ...]
    image: Image | None

    def __new__(cls, count: int, cardinalities: tuple[int, ...] = (), parts: tuple[Part, ...] = (),
                image: Image | None = None) -> Features:
        self = super().__new__(cls, count)
        if cardinalities and len(cardinalities) != count:
            raise ValueError(f"{len(cardinalities)} cardinalities for {count} features")
        if sum(map(bool, (cardinalities, parts, image is not None))) > 1:
            raise ValueError("features are categorical, an image or made of parts: one of them")
        if parts and (sum(p.width for p in parts) != count
                      or [p.offset for p in parts] != [sum(q.width for q in parts[:i]) for i in range(len(parts))]):
            raise ValueError(f"parts {[(p.offset, p.width) for p in parts]} do not tile {count} features")
        if image is not None and image.height * image.width * image.channels != count:
            raise ValueError(f"an image of {image.height}x{image.width}x{image.channels} is not {count} features")
        self.cardinalities = tuple(int(n) for n in cardinalities)
        self.parts = tuple(Part(str(p.key), int(p.offset), int(p.width), p.features) for p in parts)
        self.image = image
        return self

    def __reduce__(self):
        return Features, (int(self), self.cardinalities, self.parts, self.image)


class Part(NamedTuple):
    """One leaf of a ``Dict`` or ``Tuple`` observation: its columns ``[offset, offset + width)`` of the row."""

    key: str
    """Its path in the observation: ``image``, ``pos.x``, ``[1]`` (a Tuple's element)."""
    offset: int
    width: int
    features: int
    """What it encodes to alone: an int (real features) or a categorical ``Features``."""


def cardinalities(num_features: int) -> tuple[int, ...]:
    """The cardinalities of categorical features (``Features``), or () for real-valued ones."""
    return getattr(num_features, "cardinalities", ())


def parts(num_features: int) -> tuple[Part, ...]:
    """The parts of a ``Dict`` or ``Tuple`` observation's features, or () for one space."""
    return getattr(num_features, "parts", ())


def categorical(num_features: int) -> bool:
    """Whether the features (or a part of them) are categorical: one embedded token may then stand alone."""
    return bool(cardinalities(num_features)) or any(categorical(p.features) for p in parts(num_features))


def image_of(num_features: int) -> Image | None:
    """The image an observation's features are (``Features.image``), or None."""
    return getattr(num_features, "image", None)


def stem_images(num_features: int) -> Image | tuple[Image | None, ...] | None:
    """What the networks' convolutional stems read: the ``Image`` of an image observation, a tuple with each
    part's ``Image`` (None for a part that is none) when a Dict or Tuple observation has an image part, else
    None. The ``image`` argument of ``forms`` and of the acting networks."""
    image = image_of(num_features)
    if image is not None:
        return image
    images = tuple(image_of(p.features) for p in parts(num_features))
    return images if any(i is not None for i in images) else None


UINT8_CATEGORIES = 256
"""A categorical part's values (``offsets[k] + value``) fit a ``uint8`` row up to this many embedding rows."""


def _fits_uint8(part: Part) -> bool:
    """Whether a part's values fit a ``uint8``: an image's, or a categorical part's of at most ``UINT8_CATEGORIES``."""
    return image_of(part.features) is not None or 0 < sum(cardinalities(part.features)) <= UINT8_CATEGORIES


def obs_dtype(num_features: int) -> type:
    """The dtype of an observation's rows on the data path: ``uint8`` for an image, and for a Dict or Tuple with an
    image part whose other parts are images or categorical of at most ``UINT8_CATEGORIES`` values (MiniGrid's
    ``image`` and ``direction``); else ``float32`` (a part of real values needs the floats: the replay then keeps
    the other parts' columns as ``uint8`` beside them, ``byte_spans``)."""
    if image_of(num_features) is not None:
        return np.uint8
    layout = parts(num_features)
    if any(image_of(p.features) is not None for p in layout) and all(map(_fits_uint8, layout)):
        return np.uint8
    return np.float32


def byte_spans(num_features: int) -> tuple[tuple[int, int], ...]:
    """The column spans ``(start, stop)`` of a float32 row (``obs_dtype``) that the replay stores as ``uint8``: a
    Dict's or Tuple's image parts and small categorical parts beside a part of real values (an image and a
    robot's joint angles), neighbouring parts merged. () for every other observation, whose rows the replay
    stores whole (an image part makes the row worth splitting: without one the floats are most of it)."""
    layout = parts(num_features)
    if obs_dtype(num_features) != np.float32 or not any(image_of(p.features) is not None for p in layout):
        return ()
    spans: list[tuple[int, int]] = []
    for p in filter(_fits_uint8, layout):
        if spans and spans[-1][1] == p.offset:
            spans[-1] = (spans[-1][0], p.offset + p.width)
        else:
            spans.append((p.offset, p.offset + p.width))
    return tuple(spans)


def row_bytes(num_features: int) -> int:
    """Bytes one observation's row takes in the replay: a byte for each ``uint8`` column, four for each float32."""
    if obs_dtype(num_features) == np.uint8:
        return int(num_features)
    stored_as_bytes = sum(stop - start for start, stop in byte_spans(num_features))
    return stored_as_bytes + 4 * (int(num_features) - stored_as_bytes)
