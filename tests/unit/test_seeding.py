"""Seeds from (run seed, stream, indices): no two workers, segments, incarnations or run seeds share a stream."""

import itertools

import numpy as np

from a2cper_dist import config
from a2cper_dist.runtime import seeding
from a2cper_dist.runtime.worker import EnvWorker


def test_neighbouring_run_seeds_and_workers_get_unrelated_seeds():
    streams = {}
    for run_seed, worker, segment, incarnation in itertools.product(range(4), range(4), range(3), (0, 12345)):
        policy, envs = seeding.worker_seeds(run_seed, worker, segment, incarnation, 4)
        streams[(run_seed, worker, segment, incarnation)] = (policy, *envs)
    everything = [s for seeds in streams.values() for s in seeds]
    assert len(set(everything)) == len(everything)  # run seed s worker 1 is not run seed s+1 worker 0, etc.
    evals = [s for run_seed in range(4) for s in seeding.eval_seeds(run_seed, 10_000, 20)]
    assert not set(evals) & set(everything) and len(set(evals)) == len(evals)
    assert seeding.learner_seed(0) not in everything


def test_the_same_key_gives_the_same_seeds():
    assert seeding.worker_seeds(3, 1, 0, 0, 8) == seeding.worker_seeds(3, 1, 0, 0, 8)
    assert seeding.eval_seeds(3, 10_000, 5) == seeding.eval_seeds(3, 10_000, 5)
    assert all(0 <= s < 2**32 for s in seeding.eval_seeds(3, 10_000, 5))


def test_a_restarted_or_resumed_worker_starts_other_episodes():
    cfg = config.load(None, ["worker.envs_per_worker=2"])
    first = EnvWorker(cfg, 1).obs
    assert np.array_equal(EnvWorker(cfg, 1).obs, first)
    assert not np.array_equal(EnvWorker(cfg, 1, incarnation=777).obs, first)
    assert not np.array_equal(EnvWorker(cfg, 1, segment=1).obs, first)
    other = config.load(None, ["worker.envs_per_worker=2", "run.seed=1"])
    assert not np.array_equal(EnvWorker(other, 0).obs, EnvWorker(cfg, 1).obs)
