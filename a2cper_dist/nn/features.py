"""How many features an observation encodes to, and whether they are categorical or an image (no torch: envs use it)."""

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
    """A feature count that also says the features are categorical (``cardinalities``) or an image (``image``).

    What ``runtime/envs.ObsEncoder`` gives for a ``Discrete`` (one feature) or ``MultiDiscrete``
    (one per component) observation. Feature k then holds ``offsets[k] + value``, its value's row
    in one embedding table of ``sum(cardinalities)`` rows, as a float32 (exact below 2^24). For an
    image (a rank-3 integer ``Box``) the count is H * W * C and the row is ``uint8``. It is an
    ``int`` everywhere else (array shapes, checkpoints, the wire).
    """

    cardinalities: tuple[int, ...]
    image: Image | None

    def __new__(cls, count: int, cardinalities: tuple[int, ...] = (), image: Image | None = None) -> Features:
        self = super().__new__(cls, count)
        if cardinalities and len(cardinalities) != count:
            raise ValueError(f"{len(cardinalities)} cardinalities for {count} features")
        if image is not None and image.height * image.width * image.channels != count:
            raise ValueError(f"an image of {image.height}x{image.width}x{image.channels} is not {count} features")
        self.cardinalities = tuple(int(n) for n in cardinalities)
        self.image = image
        return self

    def __reduce__(self):
        return Features, (int(self), self.cardinalities, self.image)


def cardinalities(num_features: int) -> tuple[int, ...]:
    """The cardinalities of categorical features (``Features``), or () for real-valued ones."""
    return getattr(num_features, "cardinalities", ())


def image_of(num_features: int) -> Image | None:
    """The image an observation's features are (``Features.image``), or None."""
    return getattr(num_features, "image", None)


def obs_dtype(num_features: int) -> type:
    """The dtype of an observation's rows on the data path: ``uint8`` for an image, else ``float32``."""
    return np.uint8 if image_of(num_features) is not None else np.float32
