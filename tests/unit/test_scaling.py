"""What scaling needs of the plain classes: the latency-bound env, async env copies, the weights' adoption lag
(one put per publication, or inline when small), the per-worker metrics, Ray's start-up concurrency."""

from __future__ import annotations

import time
import urllib.request

import gymnasium as gym
import numpy as np
import pytest
import torch
from prometheus_client.parser import text_string_to_metric_families

from a2cper_dist import config
from a2cper_dist.nn.policy import build_actor, numpy_form, state_to_numpy
from a2cper_dist.research import latency_env
from a2cper_dist.runtime.backends import startup_concurrency
from a2cper_dist.runtime.envs import make_vector_env
from a2cper_dist.runtime.loops import WeightsBoard
from a2cper_dist.runtime.types import EpisodeStats, TransitionBatch, Weights
from a2cper_dist.runtime.worker import EnvWorker
from a2cper_dist.telemetry.metrics import MetricsServer, PerWorker, RunMetrics

torch.set_num_threads(1)
ENV = f"a2cper_dist.research.latency_env:{latency_env.ENV_ID}"


def test_the_latency_env_waits_without_using_the_cpu_and_keeps_cartpoles_dynamics():
    env = gym.make(latency_env.ENV_ID, step_seconds=0.02)
    ref = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=3)
    ref_obs, _ = ref.reset(seed=3)
    np.testing.assert_array_equal(obs, ref_obs)
    wall, cpu = time.perf_counter(), time.process_time()
    for a in (0, 1, 1, 0, 1):
        obs, reward, terminated, truncated, _ = env.step(a)
        ref_obs, ref_reward, *_ = ref.step(a)
        np.testing.assert_array_equal(obs, ref_obs)
        assert reward == ref_reward
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    assert wall >= 5 * 0.02
    assert cpu < 0.5 * wall  # the wait is a sleep: the CPU stays free for the other workers
    assert gym.spec(latency_env.ENV_ID).max_episode_steps == 500
    with pytest.raises(ValueError, match="step_seconds"):
        latency_env.LatencyCartPole(step_seconds=-1)


def test_async_copies_wait_at_the_same_time_and_sync_ones_in_turn():
    times = {}
    for mode in ("sync", "async"):
        envs = make_vector_env(ENV, 4, mode, step_seconds=0.05)
        try:
            envs.reset(seed=0)
            envs.step(np.zeros(4, np.int64))  # the async copies' subprocesses have started
            t = time.perf_counter()
            for _ in range(5):
                envs.step(np.zeros(4, np.int64))
            times[mode] = time.perf_counter() - t
        finally:
            envs.close()
    assert times["sync"] >= 5 * 4 * 0.05  # four waits, one after another, per step
    assert times["async"] < 0.6 * times["sync"]  # about 5 x 0.05 s: the four waits overlap


def test_an_async_worker_makes_the_same_transitions_as_a_sync_one():
    base = [f"run.env_id={ENV}", "worker.envs_per_worker=4", "worker.chunk_size=8"]
    sync = EnvWorker(config.load(None, base), worker_index=0)
    wide = EnvWorker(config.load(None, [*base, "worker.vector_env=async"]), worker_index=0)
    try:
        assert isinstance(wide.envs, gym.vector.AsyncVectorEnv) and isinstance(sync.envs, gym.vector.SyncVectorEnv)
        for _ in range(12):
            sync.step()
            wide.step()
        a, b = TransitionBatch.concat(sync.take_chunks()), TransitionBatch.concat(wide.take_chunks())
        assert len(a) == len(b) > 0
        np.testing.assert_array_equal(a.obs, b.obs)  # same seeds, same policy: the same data either way
        np.testing.assert_array_equal(a.action, b.action)
    finally:
        sync.close()
        wide.close()


def test_config_checks_the_new_worker_fields():
    with pytest.raises(config.ConfigError, match="worker.vector_env"):
        config.load(None, ["worker.vector_env=threads"])
    with pytest.raises(config.ConfigError, match="worker.startup_concurrency"):
        config.load(None, ["worker.startup_concurrency=-1"])
    assert startup_concurrency(config.load(None, ["worker.num_workers=16"])) is None  # Ray's own default
    assert startup_concurrency(config.load(None, ["worker.num_workers=16", "worker.startup_concurrency=18"])) == 18


def test_a_publication_is_one_put_stamped_with_its_time_whatever_the_number_of_long_polls():
    puts = []
    board = WeightsBoard(put=lambda w: puts.append(w) or len(puts))
    polls = [board.newer_weights_ref for _ in range(32)]
    before = time.time()
    board.publish(Weights(1, 10, {}))
    assert len(puts) == 1 and before <= puts[0].published_at <= time.time()
    assert {tuple(p(0)) for p in polls} == {(1,)}  # every worker's poll answers with the one ref
    assert len(puts) == 1


def test_small_weights_travel_inline_and_large_ones_as_one_put(monkeypatch):
    from a2cper_dist.runtime import actors

    puts = []
    monkeypatch.setattr(actors.ray, "put", lambda w: puts.append(w) or f"ref{len(puts)}")
    cfg = config.load(None, [])
    actor = build_actor(cfg.network, 4, 2)
    small = Weights(1, 0, state_to_numpy(actor), acting=numpy_form(actor, 4))
    assert 0 < actors.weights_nbytes(small) <= actors.INLINE_WEIGHTS_BYTES
    assert actors.weights_reply(small) is small and not puts and actors.resolve(small) is small
    large = small._replace(state={**small.state, "big": np.zeros(actors.INLINE_WEIGHTS_BYTES // 4, np.float32)})
    assert actors.weights_nbytes(large) == actors.weights_nbytes(small) + actors.INLINE_WEIGHTS_BYTES
    assert actors.weights_reply(large) == "ref1" and puts == [large]
    many = actors.INLINE_PUBLICATION_BYTES // actors.weights_nbytes(small) + 1  # one copy per worker: too many bytes
    assert actors.weights_reply(small, many - 1) is small and actors.weights_reply(small, many) == "ref2"


def test_a_worker_reports_each_adoption_with_its_lag_once():
    cfg = config.load(None, ["worker.envs_per_worker=2"])
    w = EnvWorker(cfg, worker_index=0)
    actor = build_actor(cfg.network, 4, 2)
    state, acting = state_to_numpy(actor), numpy_form(actor, 4)
    assert w.set_weights(Weights(1, 0, state, acting=acting))  # never published (published_at 0): no lag to report
    board = WeightsBoard()
    board.publish(Weights(2, 5, state, acting=acting))
    time.sleep(0.05)
    weights = board.newer(1)
    assert w.set_weights(weights)
    (version, lag), = w.stats().adoptions
    assert version == 2 and 0.05 <= lag < 5.0
    assert w.stats().adoptions == ()
    w.close()


def _stats(steps: int, adoptions=()) -> EpisodeStats:
    return EpisodeStats(steps, 0, [], [], -1, 0, adoptions=tuple(adoptions))


def test_per_worker_rates_and_lags_skip_first_weights_and_repeated_answers():
    pw = PerWorker(window_s=10.0)
    pw.observe([_stats(0, [(1, 30.0)]), _stats(0, [(1, 30.0)])], now=100.0)
    pw.observe([_stats(500, [(2, 0.004)]), _stats(250, [(2, 0.010), (3, 0.002)])], now=102.0)
    pw.observe([_stats(1000, [(2, 0.004)]), _stats(500)], now=104.0)  # worker 0's answer seen twice
    assert pw.env_steps_per_second() == {"0": 250.0, "1": 125.0}
    assert pw.adoption_lag() == {"0": 0.004, "1": 0.002}
    assert pw.lags.count == 3 and pw.lags.sum == pytest.approx(0.016)  # not the 30 s of the start-up weights


def test_the_endpoint_shows_per_worker_rates_and_the_adoption_lag_histogram():
    metrics = RunMetrics()
    srv = MetricsServer(metrics, "127.0.0.1", 0)
    try:
        pw = PerWorker()
        pw.observe([_stats(0, [(1, 9.0)])], now=0.0)
        pw.observe([_stats(400, [(2, 0.003), (3, 0.03)])], now=2.0)
        metrics.set(a2cper_worker_env_steps_per_second=("worker", pw.env_steps_per_second()),
                    a2cper_worker_weights_adoption_lag_seconds=("worker", pw.adoption_lag()), adoption_lags=pw.lags)
        with urllib.request.urlopen(f"http://{srv.host}:{srv.port}/metrics", timeout=5) as r:
            families = {f.name: f for f in text_string_to_metric_families(r.read().decode())}
    finally:
        srv.close()
    rate = families["a2cper_worker_env_steps_per_second"].samples
    assert [(s.labels["worker"], s.value) for s in rate] == [("0", 200.0)]
    assert families["a2cper_worker_weights_adoption_lag_seconds"].samples[0].value == 0.03
    buckets = {s.labels.get("le"): s.value for s in families["a2cper_weights_adoption_lag_seconds"].samples
               if s.name.endswith("_bucket")}
    assert buckets["0.002"] == 0 and buckets["0.005"] == 1 and buckets["0.05"] == 2 and buckets["+Inf"] == 2


def test_the_peer_table_sets_rllib_beside_our_point_with_as_many_workers():
    from bench.scaling import peer_table

    ours = [{"workers": 1, "vector_env": "sync", "env_steps_per_second": 200.0},
            {"workers": 4, "vector_env": "sync", "env_steps_per_second": 800.0},
            {"workers": 1, "vector_env": "sync", "env_steps_per_second": 150.0, "repeat": True},
            {"workers": 1, "vector_env": "async", "env_steps_per_second": 999.0}]
    peers = [{"runners": 4, "env_steps_per_s": 400.0, "startup_s": 9.5},
             {"runners": 16, "env_steps_per_s": 500.0, "startup_s": 30.0},
             {"runners": 1, "error": "RuntimeError: rllib peer exited 1"}]
    rows = peer_table(ours, peers).splitlines()[2:]
    assert rows[0] == "| 4 | 800 | 400 | 2.00x | 9.5 |"
    assert rows[1].startswith("| 16 | not run | 500 |")
    assert rows[2] == "| 1 | 200 | failed: RuntimeError: rllib peer exited 1 | | |"  # not the repeat, not async


def test_solve_rows_are_ratios_to_the_first_worker_count_of_their_env():
    from bench.solve import relative_to_first

    rows = [{"env_id": "E", "workers": 1, "median_seconds": 100.0, "median_steps": 20_000},
            {"env_id": "E", "workers": 16, "median_seconds": 20.0, "median_steps": 30_000},
            {"env_id": "E", "workers": 4, "median_seconds": None, "median_steps": None},  # a seed unsolved
            {"env_id": "F", "workers": 1, "median_seconds": 10.0, "median_steps": 1_000}]
    relative_to_first(rows)
    assert (rows[1]["seconds_ratio"], rows[1]["steps_ratio"]) == (0.2, 1.5)
    assert rows[2]["seconds_ratio"] is None and rows[3]["seconds_ratio"] == 1.0


def test_paired_workers_splits_cpu_by_thread_role_and_refuses_a_dir_without_the_package(tmp_path, capsys):
    import os

    from bench import paired_workers

    before = {7: {"7": ("main", 1.0), "8": ("loop", 2.0), "9": ("worker.io", 0.5)}}
    after = {7: {"7": ("main", 1.1), "8": ("loop", 2.6), "9": ("worker.io", 0.7), "10": ("event_engine", 0.1)}}
    costs = paired_workers.group_costs(before, after, [7], steps=1000)  # a thread born in the window counts whole
    assert costs == pytest.approx({"cpu_us_per_env_step": 1000.0, "loop_thread_us": 600.0, "main_thread_us": 100.0,
                                   "ray_threads_us": 300.0})
    assert str(os.getpid()) in paired_workers.thread_cpu(os.getpid())  # every thread, the first one included
    assert paired_workers.main(["--old", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --old") and "\n" not in err
    assert paired_workers.main(["--odd-set", "worker.no_such_field=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "no_such_field" in err and "\n" not in err
