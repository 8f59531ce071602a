"""Replay shards (``replay.shards``): the picker, the shard configs, their stats and snapshots, and a run on them."""

import numpy as np
import pytest

from a2cper_dist import config, launch
from a2cper_dist.persist.checkpoint_dir import latest_checkpoint
from a2cper_dist.persist.serialization import SerializationError
from a2cper_dist.replay import PrioritizedReplay, shards, store
from a2cper_dist.runtime.backends import InProcessBackend, Resume
from a2cper_dist.runtime.driver import Driver
from a2cper_dist.runtime.envs import check_env
from bench.run import NUM_ACTIONS, OBS_DIM, random_transitions


@pytest.mark.parametrize("masses", [[1.0, 1.0], [1.0, 3.0], [5.0, 0.5, 2.0, 2.5]])
def test_the_picker_sends_each_shard_its_share_of_the_requests_within_one(masses) -> None:
    picker = shards.ShardPicker(len(masses))
    for s, m in enumerate(masses):
        picker.observe(s, m)
    share = np.array(masses) / sum(masses)
    counts = np.zeros(len(masses))
    for n in range(1, 401):
        counts[picker.pick()] += 1
        assert np.all(np.abs(counts - share * n) < 1.0 + 1e-9), (n, counts)


def test_the_picker_ignores_a_mass_that_is_not_a_positive_number() -> None:
    picker = shards.ShardPicker(2)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        picker.observe(0, bad)
    assert list(picker.mass) == [1.0, 1.0]
    assert [picker.pick() for _ in range(4)] in ([0, 1, 0, 1], [1, 0, 1, 0])


def test_a_starved_shard_sits_out_its_picks_and_then_is_asked_again() -> None:
    picker = shards.ShardPicker(3)
    picker.starved(1)
    first = [picker.pick() for _ in range(shards.STARVED_PICKS)]
    assert 1 not in first and first.count(0) == first.count(2) == shards.STARVED_PICKS // 2
    assert 1 in [picker.pick() for _ in range(3)]
    for s in range(3):
        picker.starved(s)
    assert picker.pick() in (0, 1, 2)  # every shard held back: they are asked in turn again


def test_drawn_through_the_picker_every_transition_comes_as_often_as_from_one_replay_of_all() -> None:
    """Two shards whose priorities differ: a transition's frequency is its priority over the total of both."""
    cfg = config.load(None, ["replay.capacity=64", "replay.min_size=32", "learner.batch_size=32", "replay.shards=2",
                             "worker.num_workers=2", "replay.alpha=1.0"])
    parts = store.make_stores(cfg, OBS_DIM, NUM_ACTIONS)
    rng = np.random.default_rng(0)
    for p in parts:
        p.add(random_transitions(rng, 32))
        p.limiter.ratio, p.limiter.tolerance = 1e9, 1e9  # no rate limit: only the draw is looked at
    prios = [np.arange(1, 33, dtype=np.float64), np.full(32, 4.0)]  # masses 528 and 128
    for p, pr in zip(parts, prios):
        p.tree.update(np.arange(32), pr)
    picker = shards.ShardPicker(2)
    counts = [np.zeros(32), np.zeros(32)]
    for _ in range(3000):
        s = picker.pick()
        batch = parts[s].sample(1)
        picker.observe(s, batch.mass)
        np.add.at(counts[s], batch.indices.ravel(), 1)
        # The weights a shard gives are the whole replay's: normalised in the batch, they depend on priorities only.
        probs = np.concatenate(prios)[batch.indices.ravel() + 32 * s] / 656.0
        expected = (64 * probs) ** -parts[s].beta
        np.testing.assert_allclose(batch.weights.ravel(), expected / expected.max(), rtol=1e-5)
    freq = np.concatenate(counts) / (3000 * 32)
    np.testing.assert_allclose(freq, np.concatenate(prios) / 656.0, atol=0.004)


def test_a_shard_holds_its_share_of_the_replay_and_its_own_random_stream() -> None:
    cfg = config.load(None, ["replay.capacity=100000", "replay.min_size=1000", "replay.shards=4",
                             "worker.num_workers=8", "run.seed=3", "run.total_env_steps=40000"])
    parts = [shards.shard_config(cfg, s) for s in range(4)]
    assert {(p.replay.capacity, p.replay.min_size, p.run.total_env_steps) for p in parts} == {(25_000, 250, 10_000)}
    assert parts[0].run.seed == 3 and len({p.run.seed for p in parts}) == 4
    one = config.load(None, [])
    assert shards.shard_config(one, 0) is one


def test_the_merged_stats_add_up_the_shards() -> None:
    a = {"size": 10, "capacity": 50, "inserted": 12, "sampled": 64, "priority_sum": 2.0, "priority_max": 0.5,
         "beta": 0.4, "insert_waits": 1, "sample_waits": 0, "stale_updates": 3, "retired_pushes_dropped": 0}
    b = {**a, "inserted": 20, "priority_max": 0.9, "beta": 0.6, "sample_waits": 2}
    m = shards.merge_stats([a, b])
    assert (m["size"], m["capacity"], m["inserted"], m["sampled"]) == (20, 100, 32, 128)
    assert (m["priority_sum"], m["priority_max"], m["beta"], m["sample_waits"]) == (4.0, 0.9, 0.5, 2)
    assert m["inserted_per_shard"] == [12, 20] and m["shards"] == 2
    assert shards.merge_stats([a]) is a


@pytest.mark.parametrize("bad, message", [
    (["replay.shards=0"], "replay.shards must be >= 1"),
    (["replay.shards=2", "worker.num_workers=3"], "must divide worker.num_workers"),
    (["replay.shards=2", "run.algo=reinforce"], "on-policy"),
    (["replay.shards=4", "worker.num_workers=4", "replay.capacity=200", "learner.batch_size=64",
      "replay.min_size=64"], "leaves each shard fewer slots"),
])
def test_a_shard_count_that_cannot_work_is_a_one_line_error(bad, message) -> None:
    with pytest.raises(config.ConfigError, match=message):
        config.load(None, bad)


def test_the_shards_snapshot_round_trips_and_a_checkpoint_of_another_count_is_refused() -> None:
    cfg2 = config.load(None, ["replay.shards=2", "worker.num_workers=2", "replay.capacity=1000",
                              "replay.min_size=200"])
    parts = store.make_stores(cfg2, OBS_DIM, NUM_ACTIONS)
    rng = np.random.default_rng(1)
    for i, p in enumerate(parts):
        p.add(random_transitions(rng, 40 + i))
    data = store.stores_to_bytes([store.to_bytes(p) for p in parts])
    back = store.stores_from_bytes(data, cfg2, OBS_DIM, NUM_ACTIONS, "ck")
    assert [b.inserted for b in back] == [40, 41] and all(isinstance(b, PrioritizedReplay) for b in back)
    np.testing.assert_array_equal(back[1].storage.obs[:41], parts[1].storage.obs[:41])
    one = config.load(None, ["replay.capacity=1000", "replay.min_size=200"])
    with pytest.raises(SerializationError, match="holds 2 replay shard.*--set replay.shards=2"):
        store.stores_from_bytes(data, one, OBS_DIM, NUM_ACTIONS, "ck")
    single = store.to_bytes(store.make_store(one, OBS_DIM, NUM_ACTIONS))
    with pytest.raises(SerializationError, match="holds 1 replay shard.*--set replay.shards=1"):
        store.stores_from_bytes(single, cfg2, OBS_DIM, NUM_ACTIONS, "ck")
    assert store.stores_to_bytes([single]) is single  # one shard: the checkpoint format of one replay


def test_a_run_on_two_shards_feeds_each_from_its_workers_samples_both_and_resumes_exactly(tmp_path) -> None:
    cfg = config.load(None, ["run.in_process=true", "run.total_env_steps=3000", "run.early_stop=false",
                             "eval.every_env_steps=1500", "eval.episodes=2", "replay.min_size=500",
                             "replay.shards=2", "worker.num_workers=2"])
    info = check_env(cfg.run.env_id)
    held: dict = {}
    Driver(cfg, info, tmp_path, echo=lambda line: None,
           on_poll=lambda backend, snap: held.update(b=backend, snap=snap)).run()
    first, snap = held["b"], held["snap"]
    a, b = first.replays
    # worker i pushes to shard i % 2: each shard holds exactly its worker's pushes
    pushed = [w.stats().env_steps for w in first.workers]
    assert a.inserted > 0 and b.inserted > 0 and abs(a.inserted - b.inserted) <= 0.2 * (a.inserted + b.inserted)
    assert snap.replay["shards"] == 2 and snap.replay["inserted"] == a.inserted + b.inserted
    held_back = cfg.worker.chunk_size * cfg.worker.envs_per_worker  # what a worker holds before it pushes
    assert all(0 <= p - r.inserted < held_back for p, r in zip(pushed, first.replays))
    assert a.sampled > 0 and b.sampled > 0  # the learner drew from both
    ck = latest_checkpoint(tmp_path / "checkpoints", cfg.checkpoint.max_bytes)
    launch.check_checkpoint(ck, cfg, info)
    second = InProcessBackend(cfg, info, Resume(ck.learner, ck.replay, ck.driver["env_steps"], 1))
    for ra, rb in zip(first.replays, second.replays):
        assert (ra.inserted, ra.sampled, ra.limiter.updates) == (rb.inserted, rb.sampled, rb.limiter.updates)
        np.testing.assert_array_equal(ra.tree.nodes, rb.tree.nodes)
        for x, y in zip(ra.storage, rb.storage):
            np.testing.assert_array_equal(x[: ra.size], y[: rb.size])
    with pytest.raises(SerializationError, match="--set replay.shards=2"):
        launch.check_checkpoint(ck, config.load(None, ["run.in_process=true", "replay.min_size=500"]), info)


def test_a_shard_whose_inserts_stopped_does_not_stall_the_learner() -> None:
    """Shard 1's worker is spent (or retired): its rate limiter holds every sample back for good. The learner,
    which would wait on it for ever, takes its batches from shard 0 (the deadlock the Ray test found: the learner
    parked on shard 1, shard 0's worker parked on its insert because the learner was not sampling shard 0)."""
    from a2cper_dist.runtime.learner import Learner
    from a2cper_dist.runtime.loops import LearnerLoop, LocalTransport, local_replay

    cfg = config.load(None, ["replay.shards=2", "worker.num_workers=2", "replay.capacity=2000", "replay.min_size=200",
                             "learner.batch_size=32", "learner.replay_ratio=0.5", "replay.rate_tolerance=4",
                             "learner.compile=eager"])
    parts = store.make_stores(cfg, OBS_DIM, NUM_ACTIONS)
    rng = np.random.default_rng(2)
    parts[0].add(random_transitions(rng, 1000))  # room for (1000 - 100) * 0.5 + 4 updates
    parts[1].add(random_transitions(rng, 100))  # its min_size: 4 updates, then never more
    loop = LearnerLoop(Learner(cfg, OBS_DIM, NUM_ACTIONS), [local_replay(p) for p in parts], LocalTransport(), 1, True,
                       lambda weights: None)
    updates = sum(loop.step() for _ in range(300))
    assert updates >= 100 and parts[1].limiter.updates <= 4 + 1 and parts[0].limiter.updates >= 95
    assert parts[1].limiter.sample_waits == 0  # in-process nothing waits: a held-back request answers None at once
