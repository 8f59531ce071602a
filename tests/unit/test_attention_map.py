"""attention_map.py: feature names, shares computed by hand, and the figure."""

import numpy as np
import pytest

from a2cper_dist.use import attention_map


def test_feature_names_of_classic_control_and_indices_otherwise():
    assert attention_map.feature_names("CartPole-v1", 4)[2] == "pole angle"
    assert attention_map.feature_names("MountainCar-v0", 2) == ["position", "velocity"]
    assert attention_map.feature_names("tests.x:Other-v0", 3) == ["x0", "x1", "x2"]
    assert attention_map.feature_names("CartPole-v1", 5) == ["x0", "x1", "x2", "x3", "x4"]  # not the same env


def test_mean_and_key_share_by_hand():
    # two states, one head, two features: rows are queries and sum to 1
    w = np.array([[[[1.0, 0.0], [0.5, 0.5]]], [[[0.0, 1.0], [0.5, 0.5]]]])
    mean = attention_map.mean_attention(w)
    assert np.allclose(mean, [[[0.5, 0.5], [0.5, 0.5]]])
    one = np.array([[[0.75, 0.25], [1.0, 0.0]], [[0.5, 0.5], [0.5, 0.5]]])  # two heads
    assert np.allclose(attention_map.key_share(one), [2.75 / 4, 1.25 / 4])
    with pytest.raises(ValueError, match="at least one state"):
        attention_map.mean_attention(np.zeros((0, 1, 2, 2)))


def test_plot_writes_one_panel_per_head(tmp_path):
    import matplotlib.image

    mean = np.full((4, 6, 6), 1 / 6)
    path = attention_map.plot(mean, attention_map.feature_names("Acrobot-v1", 6), tmp_path / "a" / "att.png", "t")
    image = matplotlib.image.imread(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert image.shape[1] > 2 * image.shape[0]  # four heads side by side


def test_a_dict_observations_tokens_are_named_by_their_parts():
    import gymnasium as gym

    from a2cper_dist.nn.networks import num_tokens
    from a2cper_dist.runtime.envs import ObsEncoder

    space = gym.spaces.Dict({"image": gym.spaces.Box(0, 10, (3, 3, 2), np.uint8), "direction": gym.spaces.Discrete(4),
                             "pos": gym.spaces.Tuple((gym.spaces.Box(-1, 1, (2,)), gym.spaces.MultiDiscrete([3, 2])))})
    features = ObsEncoder(space).dim
    names = attention_map.feature_names("MiniGrid-Like-v0", features, max_tokens=4, image_tokens=4)
    # the 3x3 image's stem: 2x2 cells of 2x2 pixels (image_tokens 4), one token each
    assert names == ["direction", "image cell (0, 0)", "image cell (0, 1)", "image cell (1, 0)", "image cell (1, 1)",
                     "pos[0][0]", "pos[0][1]", "pos[1][0]", "pos[1][1]"]
    assert len(names) == num_tokens(features, 4, image_tokens=4)
    assert len(attention_map.feature_names("MiniGrid-Like-v0", features, 4)) == num_tokens(features, 4) == 1 + 9 + 4
    assert attention_map.token_names(names, len(names)) == names  # the plot keeps them


def test_an_images_attention_is_a_heat_map_on_its_cells(tmp_path):
    """The tokens of an image are the stem's cells in row-major order: a map whose attention all lands on one cell
    lights that cell's pixels only, and the drawing of a real network's attention is a PNG."""
    import torch

    from a2cper_dist.config import NetworkConfig
    from a2cper_dist.nn.features import Features, Image
    from a2cper_dist.nn.policy import build_actor

    image = Image(10, 9, 2, "hwc", 1 / 255)  # 10 x 9 pixels in 2 x 2 patches: 5 x 5 cells, the last column padded
    torch.manual_seed(0)
    actor = build_actor(NetworkConfig(d_model=16, num_heads=2, hidden=16, image_tokens=25),
                        Features(10 * 9 * 2, image=image), 2)
    cells = attention_map.image_cells(Features(10 * 9 * 2, image=image), 8, 25)
    assert cells is not None and cells.key is None and cells.tokens == slice(0, 25)
    grid = cells.grid
    assert grid == (5, 5, 2) == (*actor.encoder.tokens.grid, actor.encoder.tokens.patch)  # the network's own cells
    assert attention_map.cell_names(grid)[7] == "cell (1, 2)"
    one = np.zeros(25)
    one[7] = 1.0
    heat = attention_map.cell_heat(one, grid, 10, 9)
    assert heat.shape == (10, 9) and heat.sum() == 4 and heat[2:4, 4:6].all()
    frames = np.random.default_rng(0).integers(0, 256, (6, 10 * 9 * 2), dtype=np.uint8)
    mean = attention_map.mean_attention(attention_map.attention_weights(actor, frames))
    assert mean.shape == (2, 25, 25)
    rgb = attention_map.frame_rgb(frames[0], image)
    assert rgb.shape == (10, 9, 3) and rgb.max() <= 1.0 and np.allclose(rgb[..., 0], rgb[..., 2])  # grey: 2 channels
    np.testing.assert_array_equal(cells.frame(frames[0]), rgb)
    path = attention_map.plot_image(mean, cells, frames[0], tmp_path / "cells.png", "test")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert attention_map.image_cells(4, 8, 36) is None  # feature tokens: no cells
    assert attention_map.outside(np.full(25, 0.04), cells, attention_map.cell_names(grid)) == ""  # all cells


def test_a_dicts_image_part_has_its_cells_among_the_tokens(tmp_path):
    """``image_cells`` of a Dict: the image part's tokens and columns, where the network's ``PartsTokenizer`` puts
    them (its output at those tokens is the image part's stem alone on those columns), after the parts before it
    (the Dict's keys sorted: a categorical token, then 6 features in 3 groups at max_tokens 4)."""
    import gymnasium as gym
    import torch

    from a2cper_dist.config import NetworkConfig
    from a2cper_dist.nn.policy import build_actor
    from a2cper_dist.runtime.envs import ObsEncoder

    space = gym.spaces.Dict({"a_dir": gym.spaces.Discrete(4), "b_vec": gym.spaces.Box(-1, 1, (6,)),
                             "c_img": gym.spaces.Box(0, 255, (6, 6, 3), np.uint8)})
    encoder = ObsEncoder(space)
    cells = attention_map.image_cells(encoder.dim, 4, 9)
    assert cells is not None and cells.key == "c_img" and cells.grid == (3, 3, 2)
    assert cells.tokens == slice(1 + 3, 1 + 3 + 9) and cells.columns == slice(1 + 6, 1 + 6 + 108)
    torch.manual_seed(0)
    actor = build_actor(NetworkConfig(d_model=16, num_heads=2, hidden=16, max_tokens=4, image_tokens=9), encoder.dim,
                        2)
    tokenizer = actor.encoder.tokens
    rng = np.random.default_rng(0)
    obs = {"a_dir": 3, "b_vec": rng.uniform(-1, 1, 6).astype(np.float32),
           "c_img": rng.integers(0, 256, (6, 6, 3), dtype=np.uint8)}
    row = encoder.encode_list([obs])[0]
    with torch.no_grad():
        x = torch.as_tensor(row[None])
        every, alone = tokenizer(x), list(tokenizer.parts.values())[2](x[:, cells.columns])
    assert every.shape[1] == 1 + 3 + 9
    torch.testing.assert_close(every[:, cells.tokens], alone)
    np.testing.assert_allclose(cells.frame(row), obs["c_img"] / 255.0, atol=1e-6)
    names = attention_map.feature_names("Dict-v0", encoder.dim, 4, 9)
    assert names[:5] == ["a_dir", "b_vec[0..1]", "b_vec[2..3]", "b_vec[4..5]", "c_img cell (0, 0)"]
    share = np.full(13, 0.5 / 9)
    share[:4] = [0.3, 0.1, 0.06, 0.04]
    assert attention_map.outside(share, cells, names, most=4) == ("a_dir 30%, b_vec[0..1] 10%, b_vec[2..3] 6%, "
                                                                  "b_vec[4..5] 4%")
    assert attention_map.outside(share, cells, names) == "4 tokens outside c_img 50%"
    mean = attention_map.mean_attention(attention_map.attention_weights(actor, row[None]))
    path = attention_map.plot_image(mean, cells, row, tmp_path / "dict.png", "test", names)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_attention_state_of_an_image_is_drawn_on_that_image(tmp_path):
    """``--attention-state`` with an image's values: the map is that state's (one state), drawn on its frame."""
    from a2cper_dist.use import evaluate
    from tests.trained_runs import make_run

    run, _ = make_run(tmp_path / "run", "tests.synthetic_envs:MarkedCell-v0")
    values = np.zeros((10, 10, 2), np.uint8)
    values[4, 4:6, 0] = 255  # a lying domino
    args = evaluate.build_parser().parse_args([str(run), "--trust-env-module", "--episodes", "1", "--attention",
                                               str(tmp_path / "a.png"), "--attention-state",
                                               ",".join(str(v) for v in values.ravel())])
    doc = evaluate.evaluate(args, echo=lambda line: None)
    assert doc["attention"]["states"] == 1 and len(doc["attention"]["key_share"]) == 25
    assert (tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"
