"""Recording episodes from an env's ``rgb_array`` rendering to a GIF or an MP4.

Needs the ``video`` extra (``pip install -e ".[video]"``: imageio, imageio-ffmpeg's bundled
ffmpeg for MP4, pygame for the classic-control renderers); nothing here needs a display.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np

FORMATS = (".gif", ".mp4")
INSTALL_HINT = 'video recording needs the video extra: pip install -e ".[video]"'


class VideoError(ValueError):
    """A video that cannot be recorded: the message says why."""


def check_target(path: str | Path) -> Path:
    """The video's path, after checking its format and that the writer can be imported."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise VideoError(f"--video {p}: the file name must end in {' or '.join(FORMATS)}")
    try:
        import imageio  # noqa: F401

        if p.suffix.lower() == ".mp4":
            import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise VideoError(INSTALL_HINT) from None
    return p


def check_renders(env: gym.Env, env_id: str) -> None:
    """Refuses an env that does not offer ``rgb_array`` rendering."""
    modes = (env.metadata or {}).get("render_modes") or []
    if "rgb_array" not in modes:
        raise VideoError(f"{env_id} has no rgb_array rendering (its render modes: {list(modes) or 'none'}); "
                         "--video needs one")


def check_frame(frame: object, env_id: str) -> np.ndarray:
    """One rendered frame as [H, W, 3] uint8."""
    a = np.asarray(frame) if frame is not None else None
    if a is None or a.ndim != 3 or a.shape[2] not in (3, 4):
        shape = None if a is None else a.shape
        raise VideoError(f"{env_id}: render() returned {shape}, not an [H, W, 3] image")
    return a[..., :3].astype(np.uint8, copy=False)


def write(path: str | Path, frames: Sequence[np.ndarray], fps: float) -> Path:
    """Writes ``frames`` ([H, W, 3] uint8 each) to ``path`` (.gif: looping, .mp4: H.264).

    Args:
        path: where; the suffix picks the format.
        frames: the frames in order, all of one size.
        fps: frames per second.
    """
    import imageio.v3 as iio

    p = check_target(path)
    if not frames:
        raise VideoError("no frames to write")
    p.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack(frames)
    if p.suffix.lower() == ".gif":
        iio.imwrite(p, stack, duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(p, stack, fps=fps, codec="libx264", plugin="FFMPEG", macro_block_size=2)
    return p


def read(path: str | Path) -> np.ndarray:
    """Decodes a video written by ``write`` back to its frames [N, H, W, 3]."""
    import imageio.v3 as iio

    p = Path(path)
    frames = iio.imread(p, index=None, plugin="FFMPEG") if p.suffix.lower() == ".mp4" else iio.imread(p, index=None)
    return np.asarray(frames)[..., :3]
