"""NStepBuilder: hand-made steps for two envs, n = 3, gamma = 0.5."""

from __future__ import annotations

import numpy as np
import pytest

from a2cper_dist.runtime.nstep import NStepBuilder
from a2cper_dist.runtime.types import TransitionBatch

N, GAMMA = 3, 0.5


def step(builder, obs, action, reward, next_obs, term, trunc, valid):
    """One vector step; obs/next_obs are per-env scalars (stored as [x, env])."""
    e = np.arange(len(obs), dtype=np.float32)
    p = np.array([0.01 * (a + 1) + 0.1 * i for i, a in enumerate(action)], np.float32)
    mu = np.stack([p, 1 - p], 1)  # [E, A]: the first action's probability identifies the step
    return builder.add(
        np.stack([np.asarray(obs, np.float32), e], 1), np.asarray(action, np.int64), np.asarray(reward, np.float64),
        np.stack([np.asarray(next_obs, np.float32), e], 1), np.asarray(term, bool), np.asarray(trunc, bool),
        mu, np.asarray(valid, bool))


def rows(batch: TransitionBatch | None) -> dict[tuple[float, float], tuple]:
    """{(obs x, env): (action, reward, next_obs x, discount, terminated, mu)}"""
    if batch is None:
        return {}
    out = {}
    for i in range(len(batch)):
        key = (float(batch.obs[i, 0]), float(batch.obs[i, 1]))
        assert batch.next_obs[i, 1] == batch.obs[i, 1], "next_obs from another env"
        out[key] = (int(batch.action[i]), float(batch.reward[i]), float(batch.next_obs[i, 0]),
                    float(batch.discount[i]), float(batch.terminated[i]), float(batch.behaviour_probs[i, 0]))
    return out


def test_two_envs_termination_truncation_and_autoreset() -> None:
    b = NStepBuilder(num_envs=2, obs_dim=2, n=N, gamma=GAMMA, num_actions=2)
    F, T = False, True
    emitted = []
    # Env 0: steps 0..3 of an episode that terminates at step 3, autoreset at 4, new episode from 5.
    # Env 1: steps 0..1 then a truncation, autoreset at 2, steps 3..4 terminate, autoreset at 5, new episode 6..
    # Autoreset steps carry a garbage reward (1000) that must never show up.
    script = [
        # obs          action  reward        next_obs        term    trunc   valid
        ([0, 100],   [0, 1], [1, 1],       [1, 101],       [F, F], [F, F], [T, T]),  # t=0
        ([1, 101],   [1, 0], [2, 1],       [2, 777],       [F, F], [F, T], [T, T]),  # t=1 env1 truncates
        ([2, 777],   [2, 1], [4, 1000],    [3, 200],       [F, F], [F, F], [T, F]),  # t=2 env1 autoreset
        ([3, 200],   [0, 0], [8, 3],       [99, 201],      [T, F], [F, F], [T, T]),  # t=3 env0 terminates
        ([99, 201],  [1, 1], [1000, 5],    [50, 999],      [F, T], [F, F], [F, T]),  # t=4 env0 autoreset,
                                                                                     # env1 terminates
        ([50, 999],  [2, 0], [1, 1000],    [51, 300],      [F, F], [F, F], [T, F]),  # t=5 env1 autoreset
        ([51, 300],  [0, 1], [1, 2],       [52, 301],      [F, F], [F, F], [T, T]),  # t=6
        ([52, 301],  [1, 0], [1, 2],       [53, 302],      [F, F], [F, F], [T, T]),  # t=7
    ]
    for s in script:
        emitted.append(rows(step(b, *s)))

    def mu(env, action):
        return pytest.approx(0.01 * (action + 1) + 0.1 * env)

    # t=0: nothing yet.
    assert emitted[0] == {}
    # t=1: env 1 truncated after 2 steps: both pending emitted, terminated 0, bootstrapping discounts.
    assert emitted[1] == {
        (100.0, 1.0): (1, pytest.approx(1 + 0.5 * 1), 777.0, pytest.approx(0.25), 0.0, mu(1, 1)),
        (101.0, 1.0): (0, pytest.approx(1.0), 777.0, pytest.approx(0.5), 0.0, mu(1, 0)),
    }
    # t=2: env 0 has its first full 3-step transition: 1 + 0.5*2 + 0.25*4 = 3, discount 0.125.
    assert emitted[2] == {(0.0, 0.0): (0, pytest.approx(3.0), 3.0, pytest.approx(0.125), 0.0, mu(0, 0))}
    # t=3: env 0 terminates with steps 1, 2, 3 pending: shorter horizons, terminated 1, next_obs = terminal obs.
    assert emitted[3] == {
        (1.0, 0.0): (1, pytest.approx(2 + 0.5 * 4 + 0.25 * 8), 99.0, pytest.approx(0.125), 1.0, mu(0, 1)),
        (2.0, 0.0): (2, pytest.approx(4 + 0.5 * 8), 99.0, pytest.approx(0.25), 1.0, mu(0, 2)),
        (3.0, 0.0): (0, pytest.approx(8.0), 99.0, pytest.approx(0.5), 1.0, mu(0, 0)),
    }
    # t=4: env 0 autoreset (nothing); env 1 terminates with its steps 3, 4 pending.
    assert emitted[4] == {
        (200.0, 1.0): (0, pytest.approx(3 + 0.5 * 5), 999.0, pytest.approx(0.25), 1.0, mu(1, 0)),
        (201.0, 1.0): (1, pytest.approx(5.0), 999.0, pytest.approx(0.5), 1.0, mu(1, 1)),
    }
    # t=5, t=6: env 0's new episode is still short, env 1 is resetting / short.
    assert emitted[5] == {} and emitted[6] == {}
    # t=7: env 0's new episode: 1 + 0.5 + 0.25 = 1.75 from obs 50 to next_obs 53; the 1000 never leaks in.
    assert emitted[7] == {(50.0, 0.0): (2, pytest.approx(1.75), 53.0, pytest.approx(0.125), 0.0, mu(0, 2))}
    # Pending: env 0 has steps 6, 7; env 1 has steps 6, 7.
    np.testing.assert_array_equal(b.count, [2, 2])


def test_dtypes_of_emitted_batch() -> None:
    b = NStepBuilder(num_envs=1, obs_dim=2, n=1, gamma=0.9, num_actions=2)
    out = step(b, [0], [1], [2.5], [1], [False], [False], [True])
    assert out.obs.dtype == np.float32 and out.next_obs.dtype == np.float32
    assert out.action.dtype == np.int64 and out.reward.dtype == np.float32
    assert out.discount.dtype == np.float32 and out.terminated.dtype == np.float32
    assert len(out) == 1 and out.discount[0] == pytest.approx(0.9) and out.reward[0] == pytest.approx(2.5)


def test_terminated_and_truncated_same_step_counts_as_terminated() -> None:
    b = NStepBuilder(num_envs=1, obs_dim=2, n=3, gamma=0.5, num_actions=2)
    step(b, [0], [0], [1], [1], [False], [False], [True])
    out = rows(step(b, [1], [0], [2], [9], [True], [True], [True]))
    assert out[(0.0, 0.0)][1:5] == (pytest.approx(2.0), 9.0, pytest.approx(0.25), 1.0)
    assert out[(1.0, 0.0)][1:5] == (pytest.approx(2.0), 9.0, pytest.approx(0.5), 1.0)


def test_invalid_step_with_nothing_pending_emits_nothing() -> None:
    b = NStepBuilder(num_envs=2, obs_dim=2, n=2, gamma=0.5, num_actions=2)
    assert step(b, [0, 0], [0, 0], [5, 5], [1, 1], [True, True], [False, False], [False, False]) is None
    np.testing.assert_array_equal(b.count, [0, 0])


def reference(stream, n, gamma):
    """Per-env list-based n-step reference: returns a sorted list of tuples."""
    num_envs = len(stream[0][0])
    pending = [[] for _ in range(num_envs)]
    out = []
    for obs, action, reward, next_obs, term, trunc, valid in stream:
        for e in range(num_envs):
            if not valid[e]:
                continue
            pending[e].append((obs[e], action[e], reward[e]))
            done = term[e] or trunc[e]
            while pending[e] and (done or len(pending[e]) == n):
                h = len(pending[e])
                ret = sum(gamma ** k * pending[e][k][2] for k in range(h))
                o, a, _ = pending[e].pop(0)
                out.append((e, o, a, round(ret, 4), next_obs[e], round(gamma ** h, 6), float(term[e] and done)))
                if not done:
                    break
            if done:
                pending[e] = []
    return sorted(out), sum(len(p) for p in pending)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_random_stream_matches_reference(n: int) -> None:
    rng = np.random.default_rng(n)
    num_envs, steps, gamma = 3, 300, 0.9
    just_ended = np.zeros(num_envs, bool)
    counter = 0
    stream = []
    for _ in range(steps):
        obs = np.arange(counter, counter + num_envs, dtype=np.float64)
        counter += num_envs
        next_obs = -obs - 0.5  # unique, and tells which obs it followed
        action = rng.integers(0, 4, num_envs)
        reward = rng.integers(-3, 4, num_envs).astype(np.float64)
        term = rng.random(num_envs) < 0.08
        trunc = rng.random(num_envs) < 0.05
        valid = ~just_ended
        term &= valid
        trunc &= valid
        stream.append((obs, action, reward, next_obs, term, trunc, valid))
        just_ended = term | trunc
    b = NStepBuilder(num_envs, 1, n, gamma, num_actions=2)
    got = []
    for obs, action, reward, next_obs, term, trunc, valid in stream:
        out = b.add(obs[:, None], action, reward, next_obs[:, None], term, trunc, np.full((num_envs, 2), 0.5), valid)
        if out is None:
            continue
        for i in range(len(out)):
            e = int(out.obs[i, 0]) % num_envs
            got.append((e, float(out.obs[i, 0]), int(out.action[i]), round(float(out.reward[i]), 4),
                        float(out.next_obs[i, 0]), round(float(out.discount[i]), 6), float(out.terminated[i])))
    expected, still_pending = reference(stream, n, gamma)
    assert sorted(got) == expected
    assert int(b.count.sum()) == still_pending
    # Every valid step is a transition, emitted or still pending.
    assert len(got) + still_pending == sum(int(s[-1].sum()) for s in stream)
    assert np.all(b.count <= n - 1)
