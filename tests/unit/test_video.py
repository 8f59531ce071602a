"""video.py: GIF and MP4 round trips, and the refusals."""

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("imageio")

from a2cper_dist.use import video


def frames(n=6, h=40, w=60):
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    return [np.roll(base, 5 * i, axis=1) for i in range(n)]


def test_a_gif_holds_the_frames_exactly(tmp_path):
    fs = frames()
    path = video.write(tmp_path / "v.gif", fs, fps=10)
    back = video.read(path)
    assert back.shape == (6, 40, 60, 3)
    assert np.abs(back.astype(int) - np.stack(fs)).mean() < 40  # a 256-colour palette, same frames in order
    assert np.abs(back[1].astype(int) - fs[1]).mean() < np.abs(back[1].astype(int) - fs[4]).mean()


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
