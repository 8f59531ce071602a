"""Every random stream of a run, from (run seed, stream, indices) through numpy's ``SeedSequence``.

Adding an index to a base seed (worker ``i`` seeded ``seed + i``) makes run seed ``s`` worker 1
and run seed ``s + 1`` worker 0 the same stream, so "independent" seeds of a comparison were
correlated. Here each stream is ``SeedSequence(run_seed, spawn_key=(stream, ...))``: distinct keys
give independent streams, for any run seeds. A worker's key holds its index, the run's segment
(how many times it was resumed) and its incarnation (0 for the first; a restarted actor's own
random number), so neither a resumed run nor a restarted worker replays earlier episodes.
Evaluation has its own stream, shared with ``reference`` so that the peer is scored on the same episodes.
"""

from __future__ import annotations

import numpy as np

LEARNER, WORKER, EVAL = 0, 1, 2


def seeds(run_seed: int, key: tuple[int, ...], n: int) -> list[int]:
    """``n`` 32-bit seeds (for torch, gymnasium, numpy) of the stream ``key`` of run seed ``run_seed``."""
    return [int(s) for s in np.random.SeedSequence(run_seed, spawn_key=key).generate_state(n)]


def learner_seed(run_seed: int) -> int:
    return seeds(run_seed, (LEARNER,), 1)[0]


def worker_seeds(run_seed: int, worker: int, segment: int, incarnation: int, envs: int) -> tuple[int, list[int]]:
    """(acting policy seed, the first reset seed of each env) of one worker incarnation.

    The stream's second seed is skipped: it seeded the worker's own torch network, which workers
    no longer build (they act with the learner's weights), and skipping it keeps the env seeds.
    """
    policy, _, *env_seeds = seeds(run_seed, (WORKER, worker, segment, incarnation), 2 + envs)
    return policy, env_seeds


def eval_seeds(run_seed: int, offset: int, episodes: int) -> list[int]:
    """Reset seeds of the evaluation episodes (the same at every evaluation of a run)."""
    return seeds(run_seed, (EVAL, offset), episodes)
