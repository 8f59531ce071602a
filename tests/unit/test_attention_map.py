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
    names = attention_map.feature_names("MiniGrid-Like-v0", features, max_tokens=4)
    assert names == ["direction", "image[0..4]", "image[5..9]", "image[10..14]", "image[15..17]", "pos[0][0]",
                     "pos[0][1]", "pos[1][0]", "pos[1][1]"]
    assert len(names) == num_tokens(features, 4)
    assert attention_map.token_names(names, len(names)) == names  # the plot keeps them
