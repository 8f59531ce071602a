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


def test_a_float_frame_is_scaled_and_a_small_one_enlarged():
    """MinAtar renders [10, 10, 3] floats in [0, 1]: they become 0..255 (not all 0), in blocks of 16 pixels."""
    f = np.zeros((10, 10, 3))
    f[2, 3] = (1.0, 0.5, 0.25)
    frame = video.check_frame(f, "MinAtar/Breakout-v1")
    assert frame.dtype == np.uint8 and tuple(frame[2, 3]) == (255, 128, 64)
    big = video.enlarge(frame)
    assert big.shape == (160, 160, 3) and (big[32:48, 48:64] == (255, 128, 64)).all() and big[31, 48].sum() == 0
    cartpole = np.zeros((400, 600, 3), np.uint8)
    assert video.enlarge(cartpole) is cartpole


def test_an_overlay_changes_the_frame_exactly_where_the_heat_is():
    """The heat is given over the picture at its own resolution (5 x 5 cells) and scaled to the frame's pixels;
    a pixel without heat keeps its value, a hotter one takes more of the colour map's colour."""
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    heat = np.zeros((5, 5))
    heat[1, 2], heat[4, 0] = 1.0, 0.25
    out = video.overlay(frame, heat)
    changed = (out != frame).any(axis=-1)
    expected = np.zeros((40, 60), bool)
    expected[8:16, 24:36] = expected[32:40, 0:12] = True
    np.testing.assert_array_equal(changed, expected)
    hot = np.abs(out[8:16, 24:36].astype(int) - frame[8:16, 24:36]).mean()
    warm = np.abs(out[32:40, 0:12].astype(int) - frame[32:40, 0:12]).mean()
    assert hot > warm > 0


def test_a_bar_strip_under_the_frame_leaves_the_frame_as_it_is():
    frame = np.full((30, 80, 3), 7, np.uint8)
    labels = video.label_row(["a", "b", "c", "d"], 80)
    out = video.bar_strip(frame, np.array([1.0, 0.5, 0.0, 0.25]), np.array([1.0, 0.3, 0.0, 0.0]), labels,
                          level=0.25)
    assert out.shape == (30 + video.STRIP_HEIGHT, 80, 3) and (out[:30] == 7).all()
    bars = out[30:30 + video.STRIP_HEIGHT - labels.shape[0]]
    filled = (bars != 255).any(axis=-1).sum(axis=0)  # painted pixels per column
    columns = [filled[k * 20 + 5:k * 20 + 15].min() for k in range(4)]
    assert columns[0] > columns[1] > columns[3] > 0 and columns[2] <= 1  # the level line's dots only


def recorded(tmp_path, monkeypatch, env_id, *extra):
    """Runs evaluate on a fresh run of ``env_id`` with --video (and ``extra``); returns the frames it wrote and its
    eval document."""
    from a2cper_dist.use import evaluate
    from tests.trained_runs import make_run

    run, _ = make_run(tmp_path / "run", env_id)
    kept = {}

    def write(path, frames, fps):
        kept["frames"] = np.stack(frames)
        return path

    monkeypatch.setattr(video, "write", write)
    doc = evaluate.evaluate(evaluate.build_parser().parse_args(
        [str(run), "--trust-env-module", "--episodes", "2", "--video", str(tmp_path / "v.gif"), *extra]),
        echo=lambda line: None)
    return kept["frames"], doc


MARKED = "tests.synthetic_envs:MarkedCell-v0"


def test_video_attention_draws_each_steps_heat_on_its_frame(tmp_path, monkeypatch):
    """On an image policy every frame of the episode (the reset's and one per step) carries the heat of its own
    observation: the pixels that differ from the plain recording lie in the stem's cells (2 x 2 observation
    pixels, 32 x 32 of the enlarged frame) that get more than an equal share of that step's attention, all of a
    cell's pixels where it gets clearly more, and the cells move with the state."""
    from a2cper_dist.use import attention_map, trained

    plain, doc = recorded(tmp_path / "plain", monkeypatch, MARKED)
    drawn, doc_att = recorded(tmp_path / "att", monkeypatch, MARKED, "--attention", str(tmp_path / "a.png"))
    steps = doc["lengths"][0]
    assert plain.shape == drawn.shape == (steps + 1, 160, 160, 3) and doc_att["lengths"] == doc["lengths"]
    assert doc_att["video"]["attention"] == "overlay" and doc["video"]["attention"] is None
    policy = trained.TrainedPolicy(trained.load(tmp_path / "att" / "run", trust_env_module=True), seed=0)
    changed = (drawn != plain).any(axis=-1)  # [N, 160, 160]
    cells = changed.reshape(steps + 1, 5, 32, 5, 32)
    assert 0 < changed.mean() < 1 and len({c.tobytes() for c in changed}) > 1
    from tests.synthetic_envs import MarkedCell

    env = MarkedCell()
    obs = [env.reset(seed=0)[0]]
    while len(obs) < steps + 1:  # the greedy episode again, its observations
        obs.append(env.step(int(policy.act(obs[-1])))[0])
    rows = np.stack(obs).reshape(steps + 1, -1)
    heat = attention_map.relative_heat(attention_map.state_shares(attention_map.attention_weights(policy.network,
                                                                                                 rows)))
    heat = heat.reshape(steps + 1, 5, 5)
    assert not cells.any(axis=(2, 4))[heat == 0].any()
    assert cells.all(axis=(2, 4))[heat > 0.05].all() and (heat > 0.05).sum() > steps


MARKED_AND_CUE = "tests.synthetic_envs:MarkedCellAndCue-v0"


def test_video_attention_of_a_dicts_image_part_is_a_heat_map_and_its_other_tokens_bars(tmp_path, monkeypatch):
    """A Dict of an image (``frame``) and a coin (``cue``): each frame carries the heat of its image part's cells,
    on the same scale as the cue's bar under it; the PNG is the heat map on the first frame, and the JSON's shares
    are of every token (the cue's first)."""
    from a2cper_dist.use import attention_map, trained

    plain, doc = recorded(tmp_path / "plain", monkeypatch, MARKED_AND_CUE)
    drawn, doc_att = recorded(tmp_path / "att", monkeypatch, MARKED_AND_CUE, "--attention", str(tmp_path / "a.png"))
    steps = doc["lengths"][0]
    assert doc_att["video"]["attention"] == "overlay and bars" and doc_att["lengths"] == doc["lengths"]
    assert plain.shape == (steps + 1, 160, 160, 3) and drawn.shape == (steps + 1, 160 + video.STRIP_HEIGHT, 160, 3)
    assert doc_att["attention"]["features"][:2] == ["cue", "frame cell (0, 0)"]
    assert len(doc_att["attention"]["key_share"]) == 1 + 25 and (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
    policy = trained.TrainedPolicy(trained.load(tmp_path / "att" / "run", trust_env_module=True), seed=0)
    from tests.synthetic_envs import MarkedCellAndCue

    env = MarkedCellAndCue()
    obs = [env.reset(seed=0)[0]]
    while len(obs) < steps + 1:  # the greedy episode again, its observations
        obs.append(env.step(int(policy.act(obs[-1])))[0])
    rows = policy.info.encoder.encode_list(obs)
    heat = attention_map.relative_heat(attention_map.state_shares(attention_map.attention_weights(policy.network,
                                                                                                 rows)))
    cells = (drawn[:, :160] != plain).any(axis=-1).reshape(steps + 1, 5, 32, 5, 32)
    frame_heat = heat[:, 1:].reshape(steps + 1, 5, 5)  # the frame's cells, after the cue's token
    assert not cells.any(axis=(2, 4))[frame_heat == 0].any() and cells.all(axis=(2, 4))[frame_heat > 0.05].all()
    assert (frame_heat > 0.05).sum() > steps
    strip = drawn[:, 160:]
    assert not (strip == strip[:1]).all()  # the cue's bar follows its share
    frames_seen, doc_obs = recorded(tmp_path / "obs", monkeypatch, MARKED_AND_CUE, "--video-from", "observation")
    assert doc_obs["video"]["source"] == "observation" and frames_seen.shape == (steps + 1, 160, 160, 3)


def test_video_attention_of_a_vector_policy_is_a_bar_strip(tmp_path, monkeypatch):
    plain, doc = recorded(tmp_path / "plain", monkeypatch, "CartPole-v1")
    drawn, doc_att = recorded(tmp_path / "att", monkeypatch, "CartPole-v1", "--attention", str(tmp_path / "a.png"))
    assert doc_att["video"]["attention"] == "bars" and len(drawn) == len(plain) == doc["lengths"][0] + 1
    assert drawn.shape[1:] == (400 + video.STRIP_HEIGHT, 600, 3)
    np.testing.assert_array_equal(drawn[:, :400], plain)  # the frame itself untouched
    assert not (drawn[:, 400:] == drawn[:1, 400:]).all()  # the bars follow the state


def test_an_image_policy_can_be_recorded_from_its_observation(tmp_path, monkeypatch):
    """``--video-from observation``: the frames are what the agent sees (the 10 x 10 grid, enlarged)."""
    frames, doc = recorded(tmp_path, monkeypatch, MARKED, "--video-from", "observation")
    assert frames.shape == (doc["lengths"][0] + 1, 160, 160, 3) and doc["video"]["source"] == "observation"
    assert len(np.unique(frames[0].reshape(-1, 3), axis=0)) <= 3  # grey levels of the lit channels, and black
    from a2cper_dist.config import ConfigError
    from a2cper_dist.use import evaluate

    with pytest.raises(video.VideoError, match="needs an image observation or a Dict with an image part"):
        recorded(tmp_path / "cp", monkeypatch, "CartPole-v1", "--video-from", "observation")
    with pytest.raises(ConfigError, match="--video-from needs --video"):
        evaluate._check_args(evaluate.build_parser().parse_args(["r", "--video-from", "render"]))


def test_minatar_registers_and_its_frames_are_coloured():
    """Importing ``research.minatar_env`` registers MinAtar's ids (gymnasium 1.x skips MinAtar's entry point); the
    grid is a 10 x 10 x 4 image of scale 1 and its float rendering records as colours, not as black."""
    pytest.importorskip("minatar")
    from a2cper_dist.nn.features import Image
    from a2cper_dist.runtime.envs import check_env, make_env_fn

    env_id = "a2cper_dist.research.minatar_env:MinAtar/Breakout-v1"
    info = check_env(env_id)
    assert info.encoder.dim.image == Image(10, 10, 4, "hwc", 1.0) and info.num_actions == 3
    env = make_env_fn(env_id, render_mode="rgb_array")()
    env.reset(seed=0)
    frame = video.check_frame(env.render(), env_id)
    assert frame.shape == (10, 10, 3) and frame.max() > 100 and len(np.unique(frame.reshape(-1, 3), axis=0)) >= 3
