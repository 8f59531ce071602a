"""video.py: GIF and MP4 round trips, and the refusals."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("imageio")

from a2cper_dist.use import video


def frames(n=6, h=40, w=60, colours=64):
    """Distinct frames (a pattern rolled sideways) of ``colours`` random colours: within a GIF's 256."""
    rng = np.random.default_rng(0)
    palette = rng.integers(0, 256, (colours, 3), dtype=np.uint8)
    base = palette[rng.integers(0, colours, (h, w))]
    return [np.roll(base, 5 * i, axis=1) for i in range(n)]


def test_a_gif_holds_the_frames_exactly(tmp_path):
    """Frames of at most 256 colours (CartPole's are a handful) come back bit for bit, in order."""
    fs = frames()
    back = video.read(video.write(tmp_path / "v.gif", fs, fps=10))
    np.testing.assert_array_equal(back, np.stack(fs))


def test_an_mp4_holds_the_frames(tmp_path):
    pytest.importorskip("imageio_ffmpeg")
    fs = [np.full((40, 60, 3), 20 * i, np.uint8) for i in range(8)]
    back = video.read(video.write(tmp_path / "v.mp4", fs, fps=10))
    assert back.shape == (8, 40, 60, 3)
    assert np.allclose(back.reshape(8, -1).mean(1), [20 * i for i in range(8)], atol=6)


class HumanOnly(gym.Env):
    metadata = {"render_modes": ["human"]}


def test_refusals(tmp_path):
    with pytest.raises(video.VideoError, match="must end in .gif or .mp4"):
        video.check_target(tmp_path / "v.avi")
    with pytest.raises(video.VideoError, match=r"has no rgb_array rendering \(its render modes: \['human'\]\)"):
        video.check_renders(HumanOnly(), "HumanOnly-v0")
    video.check_renders(gym.make("CartPole-v1"), "CartPole-v1")
    with pytest.raises(video.VideoError, match="not an"):
        video.check_frame(None, "X-v0")
