"""envs.py (observation encoding, env checks), evaluation.py (Evaluator) and the acting policy."""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest
import torch

from a2cper_dist.config import NetworkConfig
from a2cper_dist.nn.policy import ActingPolicy, build_actor
from a2cper_dist.research import distractor_env
from a2cper_dist.runtime.envs import EnvError, ObsEncoder, check_env, make_vector_env, resolve_env_id
from a2cper_dist.use.episodes import Evaluator

torch.set_num_threads(1)


# --- ObsEncoder ---------------------------------------------------------------------------


def test_discrete_is_one_categorical_feature() -> None:
    enc = ObsEncoder(gym.spaces.Discrete(500))  # Taxi: one token, not 500
    assert enc.kind == "embed" and enc.dim == 1 and enc.dim.cardinalities == (500,)
    out = enc(np.array([2, 0, 499]))
    np.testing.assert_array_equal(out, [[2], [0], [499]])
    assert out.dtype == np.float32


def test_discrete_start_is_taken_off() -> None:
    enc = ObsEncoder(gym.spaces.Discrete(3, start=5))
    np.testing.assert_array_equal(enc(np.array([5, 7])), [[0], [2]])


def test_multidiscrete_is_one_categorical_feature_per_component_in_one_table() -> None:
    enc = ObsEncoder(gym.spaces.MultiDiscrete([3, 5, 2]))
    assert enc.dim == 3 and enc.dim.cardinalities == (3, 5, 2)
    # rows of one table of 3 + 5 + 2: component k's values start at 0, 3 and 8
    np.testing.assert_array_equal(enc(np.array([[2, 0, 1], [0, 4, 0]])), [[2, 3, 9], [0, 7, 8]])
    grid = ObsEncoder(gym.spaces.MultiDiscrete([[2, 2], [3, 3]]))
    assert grid.dim.cardinalities == (2, 2, 3, 3)
    np.testing.assert_array_equal(grid(np.array([[[1, 0], [2, 1]]])), [[1, 2, 6, 8]])
    import pickle

    assert pickle.loads(pickle.dumps(enc.dim)).cardinalities == (3, 5, 2)  # it reaches Ray actors whole


def test_box_is_flattened_to_float32() -> None:
    enc = ObsEncoder(gym.spaces.Box(-1, 1, shape=(2, 3), dtype=np.float64))
    assert enc.dim == 6
    obs = np.arange(12, dtype=np.float64).reshape(2, 2, 3)
    out = enc(obs)
    assert out.shape == (2, 6) and out.dtype == np.float32
    np.testing.assert_array_equal(out[1], [6, 7, 8, 9, 10, 11])


def test_dict_and_tuple_are_their_leaves_side_by_side_in_key_order() -> None:
    space = gym.spaces.Dict({"pos": gym.spaces.Box(-1, 1, (2,)), "dir": gym.spaces.Discrete(4, start=1),
                             "more": gym.spaces.Tuple((gym.spaces.MultiDiscrete([3, 2]), gym.spaces.Box(0, 1, (1,))))})
    enc = ObsEncoder(space)
    parts = enc.dim.parts
    assert [(p.key, p.offset, p.width) for p in parts] == [("dir", 0, 1), ("more[0]", 1, 2), ("more[1]", 3, 1),
                                                           ("pos", 4, 2)]  # gymnasium sorts a Dict's keys
    assert enc.dim == 6 and enc.dim.cardinalities == ()
    assert parts[0].features.cardinalities == (4,) and parts[1].features.cardinalities == (3, 2)
    assert parts[3].features == 2 and not hasattr(parts[3].features, "cardinalities")
    one = {"pos": np.array([0.5, -0.25], np.float32), "dir": 3, "more": (np.array([2, 1]), np.array([0.75]))}
    # each categorical part has its own table: "dir" 3 - start 1 = row 2; "more[0]" rows 2 and 3 + 1
    want = [[2, 2, 4, 0.75, 0.5, -0.25]]
    np.testing.assert_array_equal(enc.encode_list([one]), want)
    batch = {"pos": np.array([[0.5, -0.25]] * 2, np.float32), "dir": np.array([3, 3]),
             "more": (np.array([[2, 1]] * 2), np.array([[0.75]] * 2))}  # what a vector env returns
    np.testing.assert_array_equal(enc(batch), want * 2)
    x, single = enc.encode(one)
    assert single and x.shape == (1, 6)
    x, single = enc.encode(batch)
    assert not single and x.shape == (2, 6)
    with pytest.raises(ValueError, match="part 'dir'"):
        enc.encode({"dir": np.zeros((2, 2)), "pos": 0, "more": 0})
    import pickle

    assert pickle.loads(pickle.dumps(enc.dim)).parts == parts  # it reaches Ray actors whole


@pytest.mark.parametrize("space, message", [
    (gym.spaces.Dict({"image": gym.spaces.Box(0, 1, (2, 2)), "mission": gym.spaces.Text(8)}),
     "observation key 'mission': Text(1, 8, charset=*) is not supported; drop it with env wrapper FilterObservation"),
    (gym.spaces.Dict({"a": gym.spaces.Dict({"g": gym.spaces.Graph(gym.spaces.Box(0, 1, (2,)), None)})}),
     "observation key 'a.g': Graph("),
    (gym.spaces.Tuple((gym.spaces.Discrete(2), gym.spaces.Sequence(gym.spaces.Discrete(2)))),
     "observation key '[1]': Sequence(Discrete(2), stack=False) is not supported; drop it with an observation wrapper"),
    (gym.spaces.Dict({"video": gym.spaces.Box(0, 1, (2, 3, 3, 3)), "step": gym.spaces.Discrete(4)}),
     "observation key 'video': Box(0.0, 1.0, (2, 3, 3, 3), float32) of rank 4 is not supported (at most 3, or an "
     "image of integers in [0, 255])"),
    (gym.spaces.Box(0, 1, (2, 2, 2, 2)), "observation space Box(0.0, 1.0, (2, 2, 2, 2), float32) of rank 4"),
    (gym.spaces.Text(5), "observation space Text(1, 5, charset=*) is not supported; supported: Box (up to rank 3; "
                         "an image of integers in [0, 255] up to rank 4), Discrete, MultiDiscrete, MultiBinary, and "
                         "Dict and Tuple of them"),
    (gym.spaces.Box(0, 1, shape=(100, 100)), "encodes to 10000 features"),
    (gym.spaces.Dict({"big": gym.spaces.Box(0, 1, (3000,)), "more": gym.spaces.Box(0, 1, (3000,))}),
     "encodes to 6000 features"),
])
def test_unsupported_spaces_are_one_line_errors_naming_the_space_and_key(space: gym.Space, message: str) -> None:
    """``*`` stands for a Text space's charset (its order varies)."""
    with pytest.raises(EnvError) as err:
        ObsEncoder(space)
    text = re.sub(r"charset=[^)]*\)", "charset=*)", str(err.value))
    assert message in text and "\n" not in text


def test_a_float_box_of_rank_3_in_a_dict_is_features() -> None:
    enc = ObsEncoder(gym.spaces.Dict({"grid": gym.spaces.Box(0, 1, (2, 3, 4)), "d": gym.spaces.Discrete(2)}))
    assert [(p.key, p.width) for p in enc.dim.parts] == [("d", 1), ("grid", 24)]


# --- check_env ----------------------------------------------------------------------------


def test_check_env_cartpole() -> None:
    info = check_env("CartPole-v1")
    assert info.env_id == "CartPole-v1"
    assert info.num_actions == 2 and info.action_start == 0 and info.encoder.dim == 4
    assert info.reward_threshold == 475.0


def test_check_env_discrete_observations() -> None:
    info = check_env("FrozenLake-v1")
    assert info.encoder.kind == "embed" and info.encoder.dim == 1 and info.num_actions == 4
    assert info.encoder.dim.cardinalities == (16,)


def test_the_distractor_env_is_cartpole_among_noise_features() -> None:
    env_id = f"a2cper_dist.research.distractor_env:{distractor_env.ENV_ID}"
    info = check_env(env_id)
    assert info.encoder.dim == 64 and info.num_actions == 2 and info.reward_threshold == 475.0
    assert distractor_env.state_positions(64) == (0, 16, 32, 48)  # one per group of 8 features: tokens 0, 2, 4, 6
    env, ref = gym.make(distractor_env.ENV_ID), gym.make("CartPole-v1")
    obs, _ = env.reset(seed=5)
    ref_obs, _ = ref.reset(seed=5)
    positions = list(distractor_env.state_positions(64))
    noise = np.delete(obs, positions)
    np.testing.assert_array_equal(obs[positions], ref_obs)
    again, _ = gym.make(distractor_env.ENV_ID).reset(seed=5)
    np.testing.assert_array_equal(again, obs)  # the seed decides the noise too
    done = False
    for t in range(200):
        a = t % 3 % 2
        obs, reward, terminated, truncated, _ = env.step(a)
        ref_obs, ref_reward, ref_terminated, ref_truncated, _ = ref.step(a)
        np.testing.assert_array_equal(obs[positions], ref_obs)  # CartPole's own dynamics and rewards
        assert (reward, terminated, truncated) == (ref_reward, ref_terminated, ref_truncated)
        assert not np.array_equal(np.delete(obs, positions), noise)  # a fresh draw every step
        if terminated or truncated:
            done = True
            break
    assert done
    assert 0.8 < noise.std() < 1.2 and env.observation_space.shape == (64,)
    assert distractor_env.DistractorCartPole(features=16).observation_space.shape == (16,)
    with pytest.raises(ValueError, match="features"):
        distractor_env.DistractorCartPole(features=3)


def test_check_env_rejects_continuous_actions() -> None:
    with pytest.raises(EnvError, match="Discrete"):
        check_env("Pendulum-v1")


def test_check_env_unknown_id() -> None:
    with pytest.raises(EnvError, match="NoSuchEnv-v0"):
        check_env("NoSuchEnv-v0")


def test_module_prefix() -> None:
    assert resolve_env_id("gymnasium:CartPole-v1") == "CartPole-v1"
    assert resolve_env_id("CartPole-v1") == "CartPole-v1"
    with pytest.raises(EnvError, match="no_such_module_xyz"):
        check_env("no_such_module_xyz:Foo-v0")


def test_vector_env_autoresets_on_the_next_step() -> None:
    """The worker relies on gymnasium's next-step autoreset: the step after an episode end is a reset."""
    envs = make_vector_env("CartPole-v1", 2)
    envs.reset(seed=[0, 1])
    done_step = None
    for t in range(200):
        obs, reward, term, trunc, _ = envs.step(np.array([0, 0]))
        if done_step is not None:
            # The step right after the end: reward 0, not done, obs is a fresh reset state.
            assert reward[0] == 0.0 and not term[0] and not trunc[0]
            assert np.all(np.abs(obs[0]) <= 0.05)
            break
        if term[0] or trunc[0]:
            done_step = t
            assert abs(obs[0, 2]) > 12 * 2 * math.pi / 360 or abs(obs[0, 0]) > 2.4  # the real final obs
    assert done_step is not None
    envs.close()


# --- policy and evaluation ----------------------------------------------------------------


def fixed_actor(obs_dim: int, bias: list[float]):
    torch.manual_seed(0)
    actor = build_actor(NetworkConfig(), obs_dim, len(bias))
    with torch.no_grad():
        actor.out.weight.zero_()
        actor.out.bias.copy_(torch.tensor(bias))
    return actor


def test_acting_policy_samples_in_proportion_and_reports_mu() -> None:
    policy = ActingPolicy(fixed_actor(4, [0.0, math.log(3.0)]), seed=0)  # pi = [0.25, 0.75] everywhere
    obs = np.zeros((4000, 4), np.float32)
    actions, mu = policy.sample(obs)
    assert actions.shape == (4000,) and mu.dtype == np.float32
    frac = actions.mean()
    assert abs(frac - 0.75) <= 4 * math.sqrt(0.75 * 0.25 / 4000)
    np.testing.assert_allclose(mu, np.tile([0.25, 0.75], (4000, 1)), rtol=1e-5)
    np.testing.assert_array_equal(policy.greedy(obs[:3]), [1, 1, 1])


def test_build_actor_attention_needs_two_features() -> None:
    with pytest.raises(ValueError, match="encoder=mlp"):
        build_actor(NetworkConfig(), 1, 2)
    build_actor(NetworkConfig(encoder="mlp"), 1, 2)


def manual_episode(env_id: str, seed: int, action: int) -> tuple[float, int]:
    env = gym.make(env_id)
    env.reset(seed=seed)
    total, length = 0.0, 0
    while True:
        _, r, term, trunc, _ = env.step(action)
        total += r
        length += 1
        if term or trunc:
            env.close()
            return total, length


@pytest.mark.parametrize("env_id, action, num_actions", [("CartPole-v1", 0, 2), ("FrozenLake-v1", 2, 4)])
def test_evaluator_matches_manual_rollouts(env_id: str, action: int, num_actions: int) -> None:
    info = check_env(env_id)
    bias = [0.0] * num_actions
    bias[action] = 5.0
    policy = ActingPolicy(fixed_actor(info.encoder.dim, bias), seed=0)
    ev = Evaluator(info, episodes=4, first_seed=100)
    res = ev.run(policy)
    expected = [manual_episode(env_id, 100 + i, action) for i in range(4)]
    assert res.returns == [r for r, _ in expected]
    assert res.lengths == [n for _, n in expected]
    assert res.mean == pytest.approx(np.mean([r for r, _ in expected]))
    assert res.std == pytest.approx(np.std([r for r, _ in expected]))
    # Each run reseeds: the same policy gives the same result.
    assert ev.run(policy) == res
    ev.close()


def test_evaluator_cartpole_lengths_vary_with_seed() -> None:
    info = check_env("CartPole-v1")
    ev = Evaluator(info, episodes=6, first_seed=0)
    res = ev.run(ActingPolicy(fixed_actor(4, [5.0, 0.0]), seed=0))
    ev.close()
    # Always pushing left fails within a few steps; returns equal lengths on CartPole.
    assert all(8 <= n <= 15 for n in res.lengths)
    assert res.returns == [float(n) for n in res.lengths]
    assert len(set(res.lengths)) > 1  # episode i is seeded first_seed + i, not all with one seed


def test_a_dict_of_one_part_is_that_part_alone_an_image_too() -> None:
    """``FilterObservation(filter_keys=["image"])`` (MiniGrid's image alone) leaves a Dict of one key: it is encoded
    as that space alone, so an image keeps its conv stem; a Dict of two keys lays its parts side by side."""
    from a2cper_dist.nn.features import image_of, parts

    frame = gym.spaces.Box(0, 255, (7, 7, 3), np.uint8)
    one = ObsEncoder(gym.spaces.Dict({"image": frame}))
    assert image_of(one.dim) is not None and not parts(one.dim) and int(one.dim) == 147
    obs = {"image": np.arange(147, dtype=np.uint8).reshape(7, 7, 3)}
    rows, single = one.encode(obs)
    assert single and rows.dtype == np.uint8 and rows.tolist() == [list(range(147))]
    batch = {"image": np.stack([obs["image"], obs["image"][::-1]])}
    assert one(batch).shape == (2, 147)
    two = ObsEncoder(gym.spaces.Dict({"image": frame, "direction": gym.spaces.Discrete(4)}))
    assert [p.key for p in parts(two.dim)] == ["direction", "image"] and two(
        {"image": batch["image"], "direction": np.array([1, 3])}).dtype == np.uint8  # every value fits a uint8


def test_an_image_beside_other_parts_gets_a_stem_of_its_own() -> None:
    """A Dict's image part (MiniGrid's ``image`` beside its ``direction``) is an image to the networks: its columns
    of the row hold its values exactly (uint8, as the direction's fit too), ``stem_images`` names it, and the
    attention encoder gives it the cells of a convolutional stem, so a frame wider than ``MAX_FEATURES`` values
    fits beside a few features."""
    from a2cper_dist.config import NetworkConfig
    from a2cper_dist.nn.features import Image, image_of, parts, stem_images
    from a2cper_dist.nn.networks import ConvTokenizer, num_tokens
    from a2cper_dist.nn.policy import build_actor
    from a2cper_dist.runtime.envs import MAX_FEATURES

    frame = gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    enc = ObsEncoder(gym.spaces.Dict({"frame": frame, "direction": gym.spaces.Discrete(4)}))
    assert int(enc.dim) == 1 + 64 * 64 * 3 > MAX_FEATURES
    assert image_of(enc.dim) is None and stem_images(enc.dim) == (None, Image(64, 64, 3, "hwc", 1 / 255))
    pixels = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    rows = enc({"frame": pixels, "direction": np.array([2, 0])})
    assert rows.dtype == np.uint8 and rows[:, 0].tolist() == [2, 0]
    np.testing.assert_array_equal(rows[:, 1:], pixels.reshape(2, -1))
    actor = build_actor(NetworkConfig(d_model=16, num_heads=2, hidden=24, image_tokens=16), enc.dim, 3)
    assert isinstance(actor.encoder.tokens.parts["p1_1_12288"], ConvTokenizer)
    assert num_tokens(enc.dim, 8, image_tokens=16) == 1 + 16
    assert actor(torch.from_numpy(rows)).shape == (2, 3)
    assert [p.key for p in parts(enc.dim)] == ["direction", "frame"]


def test_a_dicts_rows_are_uint8_only_when_every_value_fits() -> None:
    """An image part beside images and small categorical parts: uint8 rows, a quarter of the bytes on the data path
    (worker, n-step builder, replay); beside real values, or a categorical part of 256 values or more: float32."""
    from a2cper_dist.nn.features import obs_dtype

    frame = gym.spaces.Box(0, 255, (4, 4, 3), np.uint8)
    cases = [
        ({"image": frame, "direction": gym.spaces.Discrete(4)}, np.uint8),
        ({"image": frame, "other": gym.spaces.Box(0, 255, (3, 3, 1), np.uint8)}, np.uint8),
        ({"image": frame, "cells": gym.spaces.MultiDiscrete([100, 156])}, np.uint8),  # 256 rows: 0..255
        ({"image": frame, "cells": gym.spaces.MultiDiscrete([100, 157])}, np.float32),
        ({"image": frame, "speed": gym.spaces.Box(-1, 1, (2,))}, np.float32),
        ({"direction": gym.spaces.Discrete(4), "speed": gym.spaces.Box(-1, 1, (2,))}, np.float32),
    ]
    for parts_, dtype in cases:
        space = gym.spaces.Dict(parts_)
        enc = ObsEncoder(space)
        assert obs_dtype(enc.dim) is dtype and enc.dtype is dtype, parts_
        sample = space.sample()
        rows, single = enc.encode(sample)
        batch = enc({k: np.stack([v, v]) for k, v in sample.items()})
        assert single and rows.dtype == dtype and batch.dtype == dtype
        np.testing.assert_array_equal(batch[0], rows[0])
        if dtype is np.uint8:  # the same values as the float32 row of before
            floats = np.concatenate([leaf(np.asarray(sample[key])[None]).astype(np.float32)
                                     for (key,), leaf in enc.leaves], axis=1)
            np.testing.assert_array_equal(rows.astype(np.float32), floats)
