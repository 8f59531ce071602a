"""Image observations on the data path: detection and layout, uint8 rows end to end (encoder, n-step builder,
replay, snapshots, the on-policy queue), the planned memory, and the stem's shape."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from a2cper_dist import config
from a2cper_dist.config import ConfigError, ReplayConfig
from a2cper_dist.nn import policy
from a2cper_dist.nn.features import Features, Image, byte_spans, obs_dtype, row_bytes
from a2cper_dist.nn.networks import ConvTokenizer, patch_size
from a2cper_dist.persist.serialization import SerializationError
from a2cper_dist.replay import onpolicy
from a2cper_dist.replay import snapshot as replay_snapshot
from a2cper_dist.replay.onpolicy import OnPolicyQueue
from a2cper_dist.replay.prioritized import PrioritizedReplay
from a2cper_dist.replay.rows import PackedRows
from a2cper_dist.runtime.envs import EnvError, ObsEncoder, check_env
from a2cper_dist.runtime.nstep import NStepBuilder
from a2cper_dist.runtime.types import TransitionBatch

MINATAR = gym.spaces.Box(0, 1, (10, 10, 4), bool)
FRAME = Features(24 * 24 * 3, image=Image(24, 24, 3))


def test_an_integer_box_of_rank_3_is_an_image_kept_as_uint8_without_a_copy() -> None:
    enc = ObsEncoder(MINATAR)
    assert enc.kind == "image" and enc.dim == 400 and enc.dim.image == Image(10, 10, 4, "hwc", 1.0)
    frame = ObsEncoder(gym.spaces.Box(0, 255, (24, 24, 3), np.uint8))
    assert frame.dim.image == Image(24, 24, 3, "hwc", 1.0 / 255.0)
    raw = np.random.default_rng(0).integers(0, 256, (2, 24, 24, 3), dtype=np.uint8)
    rows = frame(raw)
    assert rows.dtype == np.uint8 and rows.shape == (2, 1728) and np.shares_memory(rows, raw)
    grid = enc(np.ones((3, 10, 10, 4), bool))
    assert grid.dtype == np.uint8 and grid.sum() == 1200
    import pickle

    assert pickle.loads(pickle.dumps(frame.dim)).image == frame.dim.image  # it reaches Ray actors whole


def test_the_layout_is_channels_first_only_when_the_first_axis_is_shorter_and_the_config_overrides_it() -> None:
    assert ObsEncoder(gym.spaces.Box(0, 255, (3, 24, 32), np.uint8)).dim.image == Image(24, 32, 3, "chw", 1 / 255)
    cube = gym.spaces.Box(0, 1, (10, 10, 6), np.uint8)
    assert ObsEncoder(cube).dim.image.layout == "hwc" and ObsEncoder(cube, "chw").dim.image == Image(10, 6, 10,
                                                                                                    "chw", 1.0)
    with pytest.raises(EnvError, match="image layout 'nhwc'"):
        ObsEncoder(cube, "nhwc")
    with pytest.raises(ConfigError, match="env.image_layout"):
        config.load(None, ["env.image_layout=nhwc"])


def test_what_is_not_an_image_stays_float_features() -> None:
    for space in (gym.spaces.Box(0, 1000, (4, 4, 2), np.int32), gym.spaces.Box(0, 1, (4, 4, 2), np.float32),
                  gym.spaces.Box(0, 255, (8,), np.uint8)):
        enc = ObsEncoder(space)
        assert enc.kind == "box" and enc.dim.__class__ is int and enc(space.sample()[None]).dtype == np.float32
    assert ObsEncoder(gym.spaces.Box(0, 255, (8, 6), np.uint8)).dim.image == Image(8, 6, 1, "hwc", 1 / 255)  # grey
    with pytest.raises(EnvError, match="supported images"):
        ObsEncoder(gym.spaces.Box(0, 255, (600, 600, 3), np.uint8))


def test_check_env_finds_the_image_of_the_marked_cell_env() -> None:
    info = check_env("tests.synthetic_envs:MarkedCell-v0")
    assert info.encoder.dim.image == Image(10, 10, 2, "hwc", 1.0 / 255.0) and info.num_actions == 2


def test_env_image_high_sets_the_scale_a_grid_of_indices_is_read_at() -> None:
    """MiniGrid declares its grid of indices (at most 10) as a [0, 255] Box: ``env.image_high`` says what it reaches."""
    cfg = config.load(None, ["env.image_high=10"])
    info = check_env("tests.synthetic_envs:MarkedCell-v0", cfg.env)
    assert info.encoder.dim.image == Image(10, 10, 2, "hwc", 0.1)
    grid = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (7, 7, 3), np.uint8)})  # a one-part Dict, as MiniGrid's
    assert ObsEncoder(grid, image_high=10).dim.image == Image(7, 7, 3, "hwc", 0.1)
    with pytest.raises(ConfigError, match="env.image_high must be >= 0"):
        config.load(None, ["env.image_high=-1"])


def _image_batch(n: int, f: int, start: int = 0) -> TransitionBatch:
    ids = np.arange(start, start + n)
    obs = (ids[:, None] + np.arange(f)[None]) % 256
    return TransitionBatch(obs.astype(np.uint8), ids.astype(np.int64), ids.astype(np.float32),
                           ((obs + 1) % 256).astype(np.uint8), np.full(n, 0.9, np.float32), np.zeros(n, np.float32),
                           np.full((n, 2), 0.5, np.float32))


def test_the_n_step_builder_emits_uint8_observations() -> None:
    f = Features(8, image=Image(2, 2, 2))
    builder = NStepBuilder(2, f, 2, 0.9, 2)
    obs = np.array([[250] * 8, [3] * 8], np.uint8)
    args = (np.zeros(2, np.int64), np.ones(2), obs + 1, np.zeros(2, bool), np.zeros(2, bool),
            np.full((2, 2), 0.5, np.float32), np.ones(2, bool))
    assert builder.add(obs, *args) is None
    out = builder.add(obs + 1, *args[:2], obs + 2, *args[3:])
    assert out is not None and out.obs.dtype == np.uint8 and out.next_obs.dtype == np.uint8
    np.testing.assert_array_equal(out.obs, obs)  # 250 stays 250: no float round trip
    np.testing.assert_array_equal(out.next_obs, obs + 2)


def test_the_replay_stores_uint8_and_a_snapshot_keeps_it(tmp_path) -> None:
    f = Features(12, image=Image(2, 3, 2))
    cfg = ReplayConfig(capacity=16, min_size=1)
    replay = PrioritizedReplay(cfg, f, 2, 4, 1.0, 100)
    assert replay.storage.obs.dtype == np.uint8 and replay.storage.next_obs.dtype == np.uint8
    assert PrioritizedReplay(cfg, 12, 2, 4, 1.0, 100).storage.obs.dtype == np.float32
    replay.add(_image_batch(10, 12))
    sampled = replay.sample(2)
    assert sampled.data.obs.dtype == np.uint8 and sampled.data.obs.shape == (2, 4, 12)
    path = tmp_path / "replay.msgpack"
    replay_snapshot.save(replay, path, 1 << 20)
    back = replay_snapshot.load(path, cfg, 1 << 20, obs_dim=f)
    assert back.storage.obs.dtype == np.uint8
    np.testing.assert_array_equal(back.storage.obs, replay.storage.obs)
    assert replay_snapshot.load(path, cfg, 1 << 20).storage.obs.dtype == np.uint8  # the file says its dtype
    with pytest.raises(SerializationError, match="stores uint8 observations, expected float32"):
        replay_snapshot.load(path, cfg, 1 << 20, obs_dim=12)


def test_the_on_policy_queue_round_trips_uint8_observations() -> None:
    f = Features(12, image=Image(2, 3, 2))
    queue = OnPolicyQueue(4, 2, f, 2)
    queue.add(_image_batch(6, 12))
    back = onpolicy.from_bytes(onpolicy.to_bytes(queue), OnPolicyQueue(4, 2, f, 2), 1 << 20)
    assert back.sample(1).data.obs.dtype == np.uint8
    with pytest.raises(SerializationError, match="storage 'obs' is uint8"):
        onpolicy.from_bytes(onpolicy.to_bytes(queue), OnPolicyQueue(4, 2, 12, 2), 1 << 20)


def test_the_planned_replay_memory_of_an_image_is_about_a_quarter_of_float32s() -> None:
    cfg = config.load(None, [])
    image = policy.planned_bytes(cfg, FRAME, 4)["replay"]
    as_floats = policy.planned_bytes(cfg, int(FRAME), 4)["replay"]
    assert image == cfg.replay.capacity * (2 * 1728 + 4 * 10)
    assert 0.25 < image / as_floats < 0.26
    assert obs_dtype(FRAME) is np.uint8 and obs_dtype(1728) is np.float32


def test_an_image_that_cannot_fit_is_refused_in_one_line_naming_its_shape() -> None:
    cfg = config.load(None, ["network.image_tokens=4096", "network.d_model=256"])
    big = Features(210 * 160 * 3, image=Image(210, 160, 3))
    with pytest.raises(ConfigError) as err:
        policy.check_network(cfg, big, 6, available=16 * 2 ** 30)
    assert "\n" not in str(err.value) and "210x160x3 image" in str(err.value) and "network.image_tokens" in str(
        err.value)
    small = config.load(None, ["replay.capacity=2000", "learner.batch_size=32"])
    policy.check_network(small, big, 6, available=16 * 2 ** 30)  # 36 tokens, a smaller replay and batch: it fits


def test_the_stem_keeps_at_most_image_tokens_cells() -> None:
    assert [patch_size(h, w, 36) for h, w in ((10, 10), (24, 24), (7, 7), (84, 84), (6, 6))] == [2, 4, 2, 14, 1]
    stem = ConvTokenizer(Image(24, 32, 3, "chw"), 8, 16)
    assert stem.patch == 8 and stem.grid == (3, 4)
    x = torch.randint(0, 256, (5, 24 * 32 * 3), dtype=torch.uint8)
    assert stem(x).shape == (5, 12, 8)


# --- gymnasium's wrappers, from the config -------------------------------------------------------------------

MARKED = "tests.synthetic_envs:MarkedCell-v0"


def _env_cfg(*overrides: str) -> config.Config:
    return config.load(None, [f"run.env_id={MARKED}", *overrides])


def test_wrappers_from_the_config_are_applied_in_order_and_the_stack_becomes_channels() -> None:
    cfg = _env_cfg("env.wrappers=[{name: ResizeObservation, kwargs: {shape: [5, 5]}}, "
                   "{name: FrameStackObservation, kwargs: {stack_size: 3}}]")
    assert cfg.env.wrappers[0] == {"name": "ResizeObservation", "kwargs": {"shape": [5, 5]}}
    info = check_env(cfg.run.env_id, cfg.env)
    assert info.encoder.dim.image == Image(5, 5, 6, "hwc", 1 / 255) and info.env_cfg == cfg.env
    import yaml

    again = config.merge(config.Config(), yaml.safe_load(yaml.safe_dump(cfg.to_dict())), "saved")  # the run dir
    assert again.env == cfg.env


def test_a_worker_builds_its_envs_inside_the_same_wrappers() -> None:
    from a2cper_dist.runtime.worker import EnvWorker

    cfg = _env_cfg("env.wrappers=[{name: FrameStackObservation, kwargs: {stack_size: 2}}]", "worker.envs_per_worker=2")
    worker = EnvWorker(cfg, 0)
    try:
        assert worker.obs.shape == (2, 10 * 10 * 4) and worker.obs.dtype == np.uint8
        worker.step()
        frames = worker.envs.envs[0].unwrapped.obs  # the newest frame is the last of the stack: channels 2 and 3
        np.testing.assert_array_equal(worker.obs[0].reshape(10, 10, 4)[..., 2:], frames)
    finally:
        worker.close()


@pytest.mark.parametrize("wrappers, words", [
    ("[{name: AtariPreprocessing}]", ("unknown wrapper 'AtariPreprocessing'", "known: GrayscaleObservation")),
    ("[{name: ResizeObservation, kwargs: [5, 5]}]", ("kwargs must be a mapping",)),
    ("{name: ResizeObservation}", ("must be a list",)),
    ("[{wrapper: ResizeObservation}]", ("with a name and optional kwargs",)),
])
def test_a_wrapper_off_the_list_or_malformed_is_a_one_line_config_error(wrappers: str, words: tuple) -> None:
    with pytest.raises(ConfigError) as err:
        _env_cfg(f"env.wrappers={wrappers}")
    assert "\n" not in str(err.value) and all(w in str(err.value) for w in words), str(err.value)


@pytest.mark.parametrize("wrapper, words", [
    ("{name: ResizeObservation, kwargs: {size: 3}}", ("env.wrappers[0] ResizeObservation", "size")),
    ("{name: GrayscaleObservation}", ("env.wrappers[0] GrayscaleObservation",)),  # MarkedCell is not RGB
])
def test_kwargs_or_an_env_a_wrapper_refuses_are_one_line_config_errors_at_check_env(wrapper: str, words: tuple) -> None:
    cfg = _env_cfg(f"env.wrappers=[{wrapper}]")
    with pytest.raises(ConfigError) as err:
        check_env(cfg.run.env_id, cfg.env)
    assert "\n" not in str(err.value) and all(w in str(err.value) for w in words), str(err.value)


MINIGRID = gym.spaces.Dict({"direction": gym.spaces.Discrete(4), "image": gym.spaces.Box(0, 255, (7, 7, 3), np.uint8)})


def test_a_dict_with_an_image_part_is_stored_as_uint8_and_an_older_float32_snapshot_restores() -> None:
    """MiniGrid's image and direction: the replay keeps uint8 rows (a quarter of float32's bytes per transition); a
    snapshot an earlier version wrote with float32 rows restores into them when its values are uint8's integers."""
    f = ObsEncoder(MINIGRID).dim
    cfg = ReplayConfig(capacity=16, min_size=1)
    replay = PrioritizedReplay(cfg, f, 2, 4, 1.0, 100)
    assert replay.storage.obs.dtype == np.uint8 and replay.storage.next_obs.dtype == np.uint8
    batch = _image_batch(10, int(f))
    replay.add(batch)
    np.testing.assert_array_equal(replay.storage.obs[:10], batch.obs)
    planned = config.load(None, [])
    assert policy.planned_bytes(planned, f, 4)["replay"] == planned.replay.capacity * (2 * 148 + 4 * 10)

    older = PrioritizedReplay(cfg, f, 2, 4, 1.0, 100, obs_type=np.float32)  # as the replay stored it before
    floats = [a.astype(np.float32) if name in ("obs", "next_obs") else a for name, a in zip(batch._fields, batch)]
    older.add(TransitionBatch(*floats))
    data = replay_snapshot.to_bytes(older)
    back = replay_snapshot.from_bytes(data, cfg, 1 << 20, obs_dim=f)
    assert back.storage.obs.dtype == np.uint8
    np.testing.assert_array_equal(back.storage.obs, replay.storage.obs)
    np.testing.assert_array_equal(back.storage.next_obs, replay.storage.next_obs)
    assert replay_snapshot.from_bytes(data, cfg, 1 << 20).storage.obs.dtype == np.float32  # untyped: as stored
    with pytest.raises(SerializationError, match="stores float32 observations, expected uint8"):
        replay_snapshot.from_bytes(data, cfg, 1 << 20, obs_dim=FRAME.__class__(int(f), image=Image(1, 1, 148)))
    older.storage.obs[3, 5] = 0.5  # not a uint8 value: refused, not rounded
    with pytest.raises(SerializationError, match="not integers in \\[0, 255\\]"):
        replay_snapshot.from_bytes(replay_snapshot.to_bytes(older), cfg, 1 << 20, obs_dim=f)


ROBOT = gym.spaces.Dict({"camera": gym.spaces.Box(0, 255, (4, 4, 3), np.uint8), "grip": gym.spaces.Discrete(3),
                         "joints": gym.spaces.Box(-np.pi, np.pi, (5,), np.float32),
                         "wrist": gym.spaces.Box(0, 255, (2, 2, 1), np.uint8)})
"""Key order camera, grip, joints, wrist: uint8 columns on both sides of the real part."""


def _robot_rows(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.integers(0, 256, (n, 48)), rng.integers(0, 3, (n, 1)),
                           rng.uniform(-np.pi, np.pi, (n, 5)), rng.integers(0, 256, (n, 4))], 1).astype(np.float32)


def test_a_dict_with_a_real_part_keeps_its_image_and_small_categorical_columns_as_uint8() -> None:
    """A camera and a wrist image beside joint angles and a gripper state: the row is float32 (the angles need it);
    the replay keeps the 53 columns that fit a byte as uint8 and the 5 angles as float32 (73 bytes a row, not 232),
    and gives back the float32 rows it was given, to the bit."""
    f = ObsEncoder(ROBOT).dim
    assert [(p.key, p.offset, p.width) for p in f.parts] == [("camera", 0, 48), ("grip", 48, 1), ("joints", 49, 5),
                                                             ("wrist", 54, 4)]
    assert obs_dtype(f) is np.float32 and byte_spans(f) == ((0, 49), (54, 58)) and row_bytes(f) == 53 + 4 * 5
    assert byte_spans(ObsEncoder(MINIGRID).dim) == () and byte_spans(12) == ()  # uint8 rows, and plain features
    no_image = gym.spaces.Dict({"d": gym.spaces.Discrete(3), "x": gym.spaces.Box(-1, 1, (2,))})
    assert byte_spans(ObsEncoder(no_image).dim) == ()  # no image part: the floats are most of the row

    cfg = ReplayConfig(capacity=8, min_size=1)
    replay = PrioritizedReplay(cfg, f, 2, 4, 1.0, 100)
    assert isinstance(replay.storage.obs, PackedRows) and replay.storage.obs.nbytes == 8 * 73
    whole = PrioritizedReplay(cfg, f, 2, 4, 1.0, 100, obs_type=np.float32)  # one float32 array, as before
    assert whole.storage.obs.nbytes == 8 * 232
    rows = _robot_rows(11)
    batch = TransitionBatch(rows, np.arange(11), np.arange(11, dtype=np.float32), rows[::-1].copy(),
                            np.full(11, 0.9, np.float32), np.zeros(11, np.float32), np.full((11, 2), 0.5, np.float32))
    for r in (replay, whole):
        r.add(batch)
    np.testing.assert_array_equal(replay.storage.obs[:8], rows[[8, 9, 10, 3, 4, 5, 6, 7]])  # the ring wrapped
    np.testing.assert_array_equal(replay.storage.next_obs[2:5], whole.storage.next_obs[2:5])
    a, b = replay.sample(3), whole.sample(3)  # the same seed: the same draws
    np.testing.assert_array_equal(a.indices, b.indices)
    packing = replay.storage.obs.packing
    assert a.data.obs.dtype == np.uint8 and a.data.obs.shape == (3, 4, 53 + 4 * 5)  # packed for the learner
    np.testing.assert_array_equal(packing.unpack(a.data.obs), b.data.obs)
    np.testing.assert_array_equal(packing.unpack(a.data.next_obs), b.data.next_obs)
    assert policy.replay_bytes_per_transition(f, 2) == 2 * 73 + 4 * 8


def test_packed_rows_travel_from_the_worker_and_the_learner_unpacks_them_to_the_bit() -> None:
    """A worker's chunk of such rows goes out packed (73 bytes a row, not 232), the replay takes packed rows as it
    takes float32 ones, and the learner's unpack on torch gives the float32 rows that were packed."""
    from a2cper_dist.replay.rows import packing
    from a2cper_dist.runtime.learner import Learner

    f = ObsEncoder(ROBOT).dim
    pk = packing(f)
    assert pk is not None and pk.width == 73 and packing(ObsEncoder(MINIGRID).dim) is None and packing(12) is None
    rows = _robot_rows(6, seed=2)
    rows[0, 49:54] = [np.nan, -0.0, 1e-38, -3.0e38, np.pi]  # any float32, to the bit
    packed = pk.pack(rows)
    assert packed.dtype == np.uint8 and packed.shape == (6, 73)
    np.testing.assert_array_equal(pk.unpack(packed).view(np.uint32), rows.view(np.uint32))
    replay = PrioritizedReplay(ReplayConfig(capacity=8, min_size=1), f, 2, 4, 1.0, 100)
    replay.storage.obs[:3] = packed[:3]
    replay.storage.obs[3:6] = rows[3:]
    np.testing.assert_array_equal(replay.storage.obs[:6].view(np.uint32), rows.view(np.uint32))
    with pytest.raises(ValueError, match="neither 58 features nor 73 packed bytes"):
        replay.storage.obs[:1] = rows[:1, :57]

    learner = Learner(config.load(None, ["learner.compile=eager"]), f, 2)
    n = 6
    zeros = np.zeros((1, n), np.float32)
    data = TransitionBatch(packed[None], np.zeros((1, n), np.int64), zeros, packed[None], zeros + 1, zeros,
                           np.full((1, n, 2), 0.5, np.float32))
    tensors = learner._tensors(data)
    assert tensors.obs.dtype == torch.float32 and tensors.obs.shape == (1, n, 58)
    np.testing.assert_array_equal(tensors.obs[0].numpy().view(np.uint32), rows.view(np.uint32))
    on_device = learner._unpack(torch.from_numpy(packed[None]))  # the unpack a GPU learner runs on its device
    np.testing.assert_array_equal(on_device[0].numpy().view(np.uint32), rows.view(np.uint32))
    floats = learner._tensors(data.with_obs(rows[None], rows[None]))  # float32 rows: as they are
    np.testing.assert_array_equal(floats.next_obs[0].numpy().view(np.uint32), rows.view(np.uint32))


def test_a_worker_pushes_a_packed_observations_rows_packed_and_an_on_policy_one_its_rows() -> None:
    import tests.synthetic_envs  # noqa: F401  (registers the env)
    from a2cper_dist.runtime.worker import EnvWorker

    env = "tests.synthetic_envs:MarkedCellAndSign-v0"
    for algo, dtype, width in (("a2cper", np.uint8, 200 + 4), ("ac", np.float32, 201)):
        cfg = config.load(None, [f"run.env_id={env}", f"run.algo={algo}", "worker.chunk_size=8",
                                 "worker.envs_per_worker=2"])
        worker = EnvWorker(cfg, 0)
        chunks = []
        while not chunks:
            worker.step()
            chunks = worker.take_chunks()
        assert chunks[0].obs.dtype == dtype and chunks[0].obs.shape == (8, width), algo
        assert chunks[0].next_obs.dtype == dtype
        worker.close()


def test_a_packed_replays_snapshot_keeps_it_packed_and_an_older_whole_float_snapshot_restores() -> None:
    f = ObsEncoder(ROBOT).dim
    cfg = ReplayConfig(capacity=8, min_size=1)
    rows = _robot_rows(6, seed=1)
    batch = TransitionBatch(rows, np.arange(6), np.ones(6, np.float32), rows + 0, np.full(6, 0.9, np.float32),
                            np.zeros(6, np.float32), np.full((6, 2), 0.5, np.float32))
    replay = PrioritizedReplay(cfg, f, 2, 4, 1.0, 100)
    replay.add(batch)
    data = replay_snapshot.to_bytes(replay)
    whole = PrioritizedReplay(cfg, f, 2, 4, 1.0, 100, obs_type=np.float32)
    whole.add(batch)
    saved = len(replay_snapshot.to_bytes(whole)) - len(data)
    assert abs(saved - 6 * 2 * 53 * 3) <= 16  # 3 of 4 bytes of 53 columns, twice a row (and headers)
    back = replay_snapshot.from_bytes(data, cfg, 1 << 20, obs_dim=f)
    assert isinstance(back.storage.obs, PackedRows)
    np.testing.assert_array_equal(back.storage.obs[:6], rows)
    np.testing.assert_array_equal(back.storage.next_obs[:6], rows)
    with pytest.raises(SerializationError, match="need the observation's features"):
        replay_snapshot.from_bytes(data, cfg, 1 << 20)
    with pytest.raises(SerializationError, match="stores packed observations, expected float32"):
        replay_snapshot.from_bytes(data, cfg, 1 << 20, obs_dim=Features(58))

    older = replay_snapshot.from_bytes(replay_snapshot.to_bytes(whole), cfg, 1 << 20, obs_dim=f)  # widened
    assert isinstance(older.storage.obs, PackedRows)
    np.testing.assert_array_equal(older.storage.obs[:6], rows)
    whole.storage.obs[2, 50] = 0.25  # a joint angle: any float
    np.testing.assert_array_equal(replay_snapshot.from_bytes(replay_snapshot.to_bytes(whole), cfg, 1 << 20,
                                                             obs_dim=f).storage.obs[2], whole.storage.obs[2])
    whole.storage.obs[2, 55] = 0.5  # a wrist pixel: not a uint8 value, refused rather than rounded
    with pytest.raises(SerializationError, match="not integers in \\[0, 255\\]"):
        replay_snapshot.from_bytes(replay_snapshot.to_bytes(whole), cfg, 1 << 20, obs_dim=f)


def test_a_learner_updates_on_a_dicts_uint8_rows_as_on_their_float_copy() -> None:
    """The same batch as uint8 rows and as float32 rows of the same values gives the same losses and parameters,
    for the attention and the mlp encoder."""
    from a2cper_dist.algos.a2cper import A2CPER
    from a2cper_dist.runtime.types import TensorBatch

    f = ObsEncoder(MINIGRID).dim
    rng = np.random.default_rng(0)
    obs = np.concatenate([rng.integers(0, 4, (2, 8, 1)), rng.integers(0, 11, (2, 8, 147))], 2).astype(np.uint8)
    for encoder in ("attention", "mlp"):
        results = []
        for rows in (obs, obs.astype(np.float32)):
            cfg = config.load(None, [f"network.encoder={encoder}", "learner.batch_size=8",
                                     "learner.batches_per_call=2"])
            torch.manual_seed(0)
            learner = A2CPER(cfg, f, 3, torch.device("cpu"))
            data = TensorBatch(obs=torch.from_numpy(rows), action=torch.zeros(2, 8, dtype=torch.long),
                               reward=torch.ones(2, 8), next_obs=torch.from_numpy(rows[:, ::-1].copy()),
                               discount=torch.full((2, 8), 0.9), terminated=torch.zeros(2, 8),
                               behaviour_probs=torch.full((2, 8, 3), 1 / 3))
            result = learner.update(data, torch.ones(2, 8))
            results.append((result, learner.online.flat.detach().clone()))
        (r8, flat8), (rf, flatf) = results
        assert r8.applied == rf.applied == 2
        torch.testing.assert_close(r8.delta, rf.delta)
        assert r8.stats == pytest.approx(rf.stats)
        torch.testing.assert_close(flat8, flatf)
        assert not torch.equal(flat8, A2CPER(cfg, f, 3, torch.device("cpu")).online.flat)  # it moved


@pytest.mark.parametrize("space", [
    MINIGRID, gym.spaces.Box(0, 255, (6, 6, 3), np.uint8), gym.spaces.Discrete(5),
    gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (4, 4, 1), np.uint8), "speed": gym.spaces.Box(-1, 1, (2,))}),
], ids=["minigrid-dict", "image", "discrete", "float-dict"])
def test_the_compile_warm_up_inputs_are_in_range_of_the_replays_rows(space) -> None:
    """The learner compiles on random inputs of the replay's dtype: a uint8 Dict's categorical columns must still
    index its embedding rows (random bytes did not: the compile failed, and the run stayed eager)."""
    from a2cper_dist.algos.a2cper import A2CPER

    f = ObsEncoder(space).dim
    learner = A2CPER(config.load(None, ["learner.batch_size=8"]), f, 3, torch.device("cpu"))
    loss_args, targets_args = learner.warm_up_inputs()
    assert loss_args[1].dtype == targets_args[1].dtype == (torch.uint8 if obs_dtype(f) is np.uint8 else torch.float32)
    loss, delta, _ = learner.loss_fn(*loss_args)
    assert torch.isfinite(loss) and delta.shape == (8,)
    assert torch.isfinite(learner.targets_fn(*targets_args)).all()
