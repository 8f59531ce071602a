"""Scaling on the real runtime: async env copies in Ray workers, the adoption lag and per-worker rates end to end."""

import pytest

from a2cper_dist import config
from a2cper_dist.research import latency_env
from a2cper_dist.runtime.driver import Driver
from a2cper_dist.runtime.envs import check_env

pytestmark = pytest.mark.ray


def test_async_latency_workers_report_adoptions_and_per_worker_rates(ray_cluster, tmp_path):
    cfg = config.load(None, [
        f"run.env_id=a2cper_dist.research.latency_env:{latency_env.ENV_ID}", "run.total_env_steps=3000",
        "run.early_stop=false", "eval.every_env_steps=1500", "eval.episodes=1", "replay.min_size=500",
        "learner.compile=eager", "learner.replay_ratio=0.05", "learner.batches_per_call=1", "learner.publish_every=1",
        "worker.num_workers=3", "worker.envs_per_worker=4", "worker.vector_env=async", "checkpoint.every_seconds=0",
    ])
    adoptions: dict[int, list[tuple[int, float]]] = {}

    def on_poll(backend, snap):
        for i, s in enumerate(snap.workers):
            adoptions.setdefault(i, []).extend(s.adoptions)

    lines: list[str] = []
    driver = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lines.append, on_poll=on_poll)
    summary = driver.run()
    assert summary["env_steps"] >= 3000 and summary["updates"] > 0
    for i in range(3):
        versions = [v for v, _ in adoptions[i]]
        assert versions == sorted(versions) and len(set(versions)) > 2, f"worker {i} adopted {versions}"
        later = [lag for v, lag in adoptions[i] if v > versions[0]]
        assert later and all(0 <= lag < 5.0 for lag in later)  # a publication reaches the worker within seconds
    assert driver.per_worker.lags.count > 0
    assert set(driver.per_worker.adoption_lag()) == {"0", "1", "2"}
    assert any("per worker" in line and "adopt" in line for line in lines)


def test_two_replay_shards_on_ray_train_checkpoint_and_resume(ray_cluster, tmp_path):
    """Each shard a Ray actor: both fed by their workers and sampled by the learner; the checkpoint holds both, and a
    resumed run restores them (its first poll counts every transition the first run stored)."""
    from a2cper_dist.persist.checkpoint_dir import latest_checkpoint

    sets = ["run.total_env_steps=3000", "run.early_stop=false", "eval.every_env_steps=3000", "eval.episodes=1",
            "replay.min_size=500", "learner.compile=eager", "replay.shards=2", "worker.num_workers=2"]
    cfg = config.load(None, sets)
    snaps: list = []
    summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lambda line: None,
                     on_poll=lambda backend, snap: snaps.append(snap.replay)).run()
    last = snaps[-1]
    assert summary["env_steps"] >= 3000 and summary["updates"] > 0
    assert last["shards"] == 2 and min(last["inserted_per_shard"]) > 0 and min(last["sampled_per_shard"]) > 0
    ck = latest_checkpoint(tmp_path / "checkpoints", cfg.checkpoint.max_bytes)
    more = config.load(None, [*sets, "run.total_env_steps=4500"])
    resumed: list = []
    Driver(more, check_env(more.run.env_id), tmp_path, echo=lambda line: None, resume=ck,
           on_poll=lambda backend, snap: resumed.append(snap.replay)).run()
    assert resumed[0]["inserted"] >= last["inserted"]  # restored, not empty
    assert resumed[-1]["inserted"] > resumed[0]["inserted"] and min(resumed[-1]["sampled_per_shard"]) > 0
