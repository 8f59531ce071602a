"""The Ray shells on a real (local) cluster: replay rate limiting, and a short training run."""

import json
import time

import numpy as np
import pytest

from a2cper_dist import config
from a2cper_dist.runtime.actors import remote_classes
from a2cper_dist.runtime.driver import Driver
from a2cper_dist.runtime.envs import check_env
from a2cper_dist.runtime.types import TransitionBatch

pytestmark = pytest.mark.ray


def _chunk(n: int, start: float) -> TransitionBatch:
    obs = np.arange(start, start + n, dtype=np.float32)[:, None].repeat(4, axis=1)
    return TransitionBatch(obs, np.zeros(n, np.int64), np.ones(n, np.float32), obs + 1, np.full(n, 0.99, np.float32),
                           np.zeros(n, np.float32), np.full((n, 2), 0.5, np.float32))


def test_replay_actor_waits_for_min_size_then_samples(ray_cluster):
    ray = ray_cluster
    cfg = config.load(None, ["replay.min_size=128", "learner.batch_size=32", "replay.capacity=1000"])
    Replay, _, _ = remote_classes(cfg)
    replay = Replay.remote(cfg, 4, 2)
    ray.get(replay.add.remote(_chunk(64, 0)))
    pending = replay.sample.remote(1)
    ready, _ = ray.wait([pending], timeout=1.0)
    assert not ready, "sample must wait until replay.min_size transitions are stored"
    ray.get(replay.add.remote(_chunk(64, 64)))
    sampled = ray.get(pending, timeout=10)
    assert sampled.indices.shape == (1, 32)
    assert np.all(sampled.data.obs[0, :, 0] == sampled.indices[0])  # slot i holds obs value i
    applied = ray.get(replay.update_priorities.remote(sampled.indices, sampled.generations,
                                                      np.full((1, 32), 5.0)))
    assert applied == 32
    stats = ray.get(replay.stats.remote())
    assert stats["size"] == 128 and stats["priority_max"] == 5.0 and stats["sample_waits"] == 1
    ray.kill(replay)


def test_a_packed_observations_rows_go_through_the_replay_actor_and_its_snapshot(ray_cluster):
    """A camera beside joint angles: the features reach the actor whole (its parts say which columns are bytes),
    the worker's packed rows go in, come out packed, and unpack to the rows; the actor's snapshot restores them."""
    import gymnasium as gym

    from a2cper_dist.replay import store
    from a2cper_dist.replay.rows import PackedRows, packing
    from a2cper_dist.runtime.envs import ObsEncoder

    ray = ray_cluster
    f = ObsEncoder(gym.spaces.Dict({"camera": gym.spaces.Box(0, 255, (4, 4, 3), np.uint8),
                                    "joints": gym.spaces.Box(-np.pi, np.pi, (5,), np.float32)})).dim
    pk = packing(f)
    cfg = config.load(None, ["replay.min_size=64", "learner.batch_size=16", "replay.capacity=256"])
    Replay, _, _ = remote_classes(cfg)
    replay = Replay.remote(cfg, f, 2)
    rng = np.random.default_rng(0)
    rows = np.concatenate([rng.integers(0, 256, (64, 48)), rng.uniform(-np.pi, np.pi, (64, 5))], 1).astype(np.float32)
    n = len(rows)
    ray.get(replay.add.remote(TransitionBatch(pk.pack(rows), np.zeros(n, np.int64), np.ones(n, np.float32),
                                              pk.pack(rows[::-1]), np.full(n, 0.99, np.float32),
                                              np.zeros(n, np.float32), np.full((n, 2), 0.5, np.float32))), timeout=60)
    sampled = ray.get(replay.sample.remote(1), timeout=10)
    assert sampled.data.obs.dtype == np.uint8 and sampled.data.obs.shape == (1, 16, 48 + 4 * 5)
    np.testing.assert_array_equal(pk.unpack(sampled.data.obs)[0], rows[sampled.indices[0]])
    np.testing.assert_array_equal(pk.unpack(sampled.data.next_obs)[0], rows[::-1][sampled.indices[0]])
    (back,) = store.stores_from_bytes(ray.get(replay.snapshot.remote(), timeout=10), cfg, f, 2, "test")
    assert isinstance(back.storage.obs, PackedRows)
    np.testing.assert_array_equal(back.storage.obs[:n], rows)
    ray.kill(replay)


def test_the_replay_drops_the_pushes_of_a_retired_worker_those_parked_by_the_rate_limiter_too(ray_cluster):
    ray = ray_cluster
    cfg = config.load(None, ["replay.min_size=128", "learner.batch_size=32", "replay.capacity=10000"])
    Replay, _, _ = remote_classes(cfg)
    replay = Replay.remote(cfg, 4, 2)
    ray.get(replay.ready.remote(), timeout=60)
    parked = None
    for k in range(200):  # no learner samples: the rate limiter soon parks the inserts
        ref = replay.add.remote(_chunk(64, 64 * k), 7)
        if not ray.wait([ref], timeout=1.0)[0]:
            parked = ref
            break
    assert parked is not None, "the rate limiter never held an insert"
    size = ray.get(replay.stats.remote())["size"]
    ray.get(replay.retire_worker.remote(7), timeout=10)
    ray.get(parked, timeout=10)  # woken by the retirement, and dropped
    ray.get(replay.add.remote(_chunk(64, 0), 7), timeout=10)  # arrives after it: dropped at once
    stats = ray.get(replay.stats.remote())
    assert stats["insert_waits"] == 1 and stats["size"] == size > 0 and stats["retired_pushes_dropped"] == 2
    ray.kill(replay)


def test_stopping_the_learner_wakes_the_parked_weight_polls_at_once(ray_cluster):
    ray = ray_cluster
    cfg = config.load(None, ["replay.min_size=128", "learner.batch_size=32", "learner.compile=eager"])
    Replay, Learner, _ = remote_classes(cfg)
    replay = Replay.remote(cfg, 4, 2)
    learner = Learner.remote(cfg, 4, 2, [replay])
    ray.get(learner.ready.remote(), timeout=60)
    parked = [learner.wait_newer_weights_ref.remote(10**9, 60.0) for _ in range(3)]  # no such version: they wait
    assert not ray.wait(parked, num_returns=3, timeout=1.0)[0]
    ray.get(learner.stop.remote(), timeout=30)
    done, _ = ray.wait(parked, num_returns=3, timeout=10.0)  # not the 60 s they would otherwise wait
    assert len(done) == 3 and ray.get(done) == [None, None, None]
    ray.kill(learner)
    ray.kill(replay)


def test_short_training_run_on_the_cluster(ray_cluster, tmp_path):
    cfg = config.load(None, [
        "run.total_env_steps=3000", "run.early_stop=false", "eval.every_env_steps=1500", "eval.episodes=3",
        "replay.min_size=500", "learner.publish_every=5", "worker.num_workers=2",
    ])
    summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lambda line: None).run()
    assert summary["env_steps"] >= 3000
    # The rate limiter holds updates near replay_ratio * (inserts - min_size), within its tolerance.
    replay = summary["replay"]
    expected = cfg.learner.replay_ratio * (replay["inserted"] - cfg.replay.min_size)
    # Each insert is admitted while the lag is within the tolerance, so one chunk may overshoot it.
    bound = cfg.replay.rate_tolerance + cfg.learner.replay_ratio * cfg.worker.chunk_size
    assert abs(replay["sampled"] / cfg.learner.batch_size - expected) <= bound
    assert summary["updates"] > 0
    rows = (tmp_path / "progress.csv").read_text().splitlines()
    assert len(rows) == 3  # header + 2 evaluations
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["env_steps"] == summary["env_steps"] and saved["status"] == "budget spent"
    assert (tmp_path / "curve.png").stat().st_size > 1000


@pytest.mark.parametrize("algo", ["dqn", "ac"])
def test_baselines_run_through_the_same_ray_runtime(ray_cluster, tmp_path, algo):
    """A replay baseline and an on-policy one: the on-policy queue hands each transition to the learner once."""
    cfg = config.load(None, [f"run.algo={algo}", "run.total_env_steps=3000", "run.early_stop=false",
                             "eval.every_env_steps=3000", "eval.episodes=2", "replay.min_size=500"])
    summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lambda line: None).run()
    assert summary["algo"] == algo and summary["env_steps"] >= 3000 and summary["updates"] > 0
    replay = summary["replay"]
    if algo == "ac":
        # The two counts come from one poll of two actors: a batch the queue handed out may not be trained on yet.
        in_flight = replay["sampled"] - summary["updates"] * cfg.learner.batch_size
        assert 0 <= in_flight <= cfg.learner.batches_per_call * cfg.learner.batch_size
        assert replay["sampled"] + replay["size"] <= replay["inserted"]
        assert replay["size"] <= replay["capacity"] + cfg.worker.chunk_size
    else:
        assert replay["size"] == replay["inserted"] and replay["priority_max"] > 1.0  # priorities came back



def test_an_actor_that_cannot_be_placed_is_named_and_the_others_are_removed(ray_cluster, monkeypatch):
    from ray.util import list_named_actors

    from a2cper_dist.runtime import backends

    monkeypatch.setattr(backends, "STARTUP_TIMEOUT_S", 20.0)
    cfg = config.load(None, ['resources.learner_resources={"no_such_node": 1}', "worker.num_workers=1",
                             "learner.compile=eager"])
    before = set(list_named_actors())
    with pytest.raises(backends.BackendError, match=r"not running after 20 s \([^)]*learner[^)]*\).*no_such_node"):
        backends.RayBackend(cfg, check_env(cfg.run.env_id), None, "127.0.0.2")
    deadline = time.monotonic() + 15
    while set(list_named_actors()) - before:  # the replay (which started) and the learner are gone
        assert time.monotonic() < deadline, set(list_named_actors()) - before
        time.sleep(0.2)
