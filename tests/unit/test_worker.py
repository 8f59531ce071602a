"""EnvWorker in-process on CartPole-v1: chunking, transition accounting, autoreset handling, stats, weights."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

from a2cper_dist import config
from a2cper_dist.nn.policy import build_actor, numpy_form, state_to_numpy
from a2cper_dist.runtime.types import TransitionBatch, Weights
from a2cper_dist.runtime.worker import EnvWorker

torch.set_num_threads(1)

STEPS = 300
E, CHUNK = 3, 16
X_LIMIT, THETA_LIMIT = 2.4, 12 * 2 * np.pi / 360  # CartPole-v1 termination thresholds


def is_terminal(obs: np.ndarray) -> np.ndarray:
    return (np.abs(obs[..., 0]) > X_LIMIT) | (np.abs(obs[..., 2]) > THETA_LIMIT)


def run_worker(n_step: int, steps: int = STEPS, seed: int = 0):
    cfg = config.load(None, [f"worker.envs_per_worker={E}", f"worker.chunk_size={CHUNK}",
                             f"worker.n_step={n_step}", f"run.seed={seed}"])
    w = EnvWorker(cfg, worker_index=1)
    chunks, valid_steps, lengths, returns = [], 0, [], []
    for _ in range(steps):
        valid_steps += w.step()
        chunks += w.take_chunks()
        if _ % 50 == 0:
            st = w.stats()
            lengths += st.lengths
            returns += st.returns
    st = w.stats()
    lengths += st.lengths
    returns += st.returns
    return cfg, w, chunks, valid_steps, lengths, returns, st


@pytest.fixture(scope="module")
def run3():
    out = run_worker(n_step=3)
    yield out
    out[1].close()


def test_chunks_have_exactly_chunk_size(run3) -> None:
    _, w, chunks, *_ = run3
    assert len(chunks) > 10
    assert all(len(c) == CHUNK for c in chunks)
    assert w.pending_len < CHUNK
    assert w.take_chunks() == []  # fewer than a chunk left: nothing handed out


def test_every_valid_step_is_one_transition(run3) -> None:
    cfg, w, chunks, valid_steps, lengths, _, st = run3
    emitted = sum(len(c) for c in chunks) + w.pending_len
    in_builder = int(w.builder.count.sum())
    assert np.all(w.builder.count <= cfg.worker.n_step - 1)
    assert emitted + in_builder == valid_steps == w.env_steps == st.env_steps
    # Autoreset steps are not env steps: every finished episode costs one, except those that just ended.
    assert valid_steps == STEPS * E - (st.episodes - int(w.just_ended.sum()))
    assert st.episodes > 10  # a random CartPole policy ends many short episodes in 300 steps


def all_transitions(w: EnvWorker, chunks) -> TransitionBatch:
    return TransitionBatch.concat(chunks + w.pending)


def test_no_autoreset_step_is_stored(run3) -> None:
    cfg, w, chunks, *_ , st = run3
    data = all_transitions(w, chunks)
    gamma, n = cfg.learner.gamma, cfg.worker.n_step
    # A stored obs is never a terminal obs (that is the obs of an autoreset step).
    assert not is_terminal(data.obs).any()
    term = data.terminated == 1.0
    # Terminated transitions end in a terminal obs; the others never do.
    assert is_terminal(data.next_obs[term]).all()
    assert not is_terminal(data.next_obs[~term]).any()
    # No truncation within 300 steps (limit 500): non-terminated transitions have the full n-step horizon.
    np.testing.assert_allclose(data.discount[~term], gamma ** n, rtol=1e-6)
    np.testing.assert_allclose(data.reward[~term], sum(gamma ** k for k in range(n)), rtol=1e-6)
    # Each terminated episode emits exactly one horizon-1 transition (its last step).
    last = term & np.isclose(data.discount, gamma)
    assert int(last.sum()) == st.episodes
    # A reset obs lies within +-0.05; a stored transition never jumps from anywhere to it in one 3-step span
    # by a large distance in x (cart moves < 0.02 * |v| * 3 per transition).
    assert np.abs(data.next_obs[:, 0] - data.obs[:, 0]).max() < 0.5
    assert set(np.unique(data.action)) <= {0, 1}
    assert ((data.behaviour_probs > 0) & (data.behaviour_probs <= 1)).all()
    np.testing.assert_allclose(data.behaviour_probs.sum(axis=1), 1.0, rtol=1e-5)


def test_one_step_transitions_follow_cartpole_dynamics() -> None:
    """With n = 1 each stored transition is a real env step: replaying it on a fresh env gives next_obs."""
    cfg, w, chunks, _, _, _, st = run_worker(n_step=1, steps=150, seed=2)
    data = all_transitions(w, chunks)
    w.close()
    assert st.episodes > 3 and len(data) == w.env_steps
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    for i in range(len(data)):
        env.unwrapped.state = data.obs[i].astype(np.float64)
        env.unwrapped.steps_beyond_terminated = None
        nxt, reward, term, _, _ = env.step(int(data.action[i]))
        np.testing.assert_allclose(nxt, data.next_obs[i], atol=1e-5)
        assert float(term) == data.terminated[i]
        assert data.reward[i] == reward == 1.0
        assert data.discount[i] == pytest.approx(cfg.learner.gamma)
    env.close()


def test_episode_stats_are_consistent(run3) -> None:
    _, w, _, valid_steps, lengths, returns, st = run3
    assert len(lengths) == len(returns) == st.episodes
    # CartPole gives +1 per step: a return equals its length.
    np.testing.assert_array_equal(np.asarray(returns), np.asarray(lengths, dtype=float))
    assert min(lengths) >= 8  # CartPole can't fail faster than ~8 steps
    # Finished episodes plus the ones in progress cover every valid step.
    assert sum(lengths) + int(w.episode_length.sum()) == valid_steps
    # stats() hands each episode out once.
    again = w.stats()
    assert again.returns == [] and again.lengths == [] and again.episodes == st.episodes


def test_same_seed_same_transitions() -> None:
    a = run_worker(n_step=3, steps=60, seed=5)
    b = run_worker(n_step=3, steps=60, seed=5)
    da, db = all_transitions(a[1], a[2]), all_transitions(b[1], b[2])
    for x, y in zip(da, db):
        np.testing.assert_array_equal(x, y)
    a[1].close(), b[1].close()


def test_set_weights_adopts_only_newer_versions() -> None:
    cfg = config.load(None, [f"worker.envs_per_worker={E}", f"worker.chunk_size={CHUNK}"])
    w = EnvWorker(cfg, worker_index=0)
    assert w.weights_version == -1
    torch.manual_seed(123)
    other = build_actor(cfg.network, 4, 2)
    torch.manual_seed(456)
    third = build_actor(cfg.network, 4, 2)

    def weights(version: int, updates: int, module: torch.nn.Module) -> Weights:
        return Weights(version, updates, state_to_numpy(module), acting=numpy_form(module, 4))

    x = w.obs.copy()

    def acts_as(module: torch.nn.Module) -> None:
        with torch.no_grad():
            want = module(torch.from_numpy(x)).softmax(-1).numpy()
        np.testing.assert_allclose(w.policy.probs(x), want, rtol=1e-4, atol=1e-6)

    assert w.set_weights(weights(0, 10, other))
    acts_as(other)
    assert (w.weights_version, w.weights_updates) == (0, 10)
    # Same or older version: ignored, weights unchanged.
    assert not w.set_weights(weights(0, 20, third))
    assert not w.set_weights(weights(-5, 30, third))
    acts_as(other)
    assert (w.weights_version, w.weights_updates) == (0, 10)
    # Newer: adopted, and reported in stats.
    assert w.set_weights(weights(3, 40, third))
    acts_as(third)
    st = w.stats()
    assert (st.weights_version, st.weights_updates) == (3, 40)
    # Weights without the numpy form (a network nn/forms.py has none of): refused in one line.
    with pytest.raises(ValueError, match="no numpy acting form"):
        w.set_weights(Weights(4, 50, state_to_numpy(third)))
    w.close()


def test_a_worker_acts_uniformly_until_its_first_weights() -> None:
    w = EnvWorker(config.load(None, [f"worker.envs_per_worker={E}"]), worker_index=0)
    np.testing.assert_allclose(w.policy.probs(w.obs), 0.5)
    w.close()


def test_the_worker_module_imports_no_torch() -> None:
    """Ray imports ``runtime.actors`` in every actor process: the replay's and the env workers' start without
    torch (issue 21: the import was most of a run's start-up beyond Ray's own)."""
    code = ("import sys; import a2cper_dist.runtime.actors, a2cper_dist.runtime.worker; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.strip() == "False", out.stderr


def test_a_shell_waits_for_the_names_it_looks_up(monkeypatch) -> None:
    """The driver creates the worker shells before it names the replay and the learner: a shell's lookup waits for
    a name that is not registered yet, and gives up with Ray's own error once ``wait_s`` has passed."""
    pytest.importorskip("ray")
    from a2cper_dist.runtime import actors

    registered_after = {"a2cper-replay-x": 3}
    calls: dict[str, int] = {}

    def get_actor(name):
        calls[name] = calls.get(name, 0) + 1
        if calls[name] <= registered_after.get(name, 10**9):
            raise ValueError(f"Failed to look up actor with name '{name}'")
        return f"handle of {name}"

    monkeypatch.setattr(actors.ray, "get_actor", get_actor)
    assert actors.named_actor("a2cper-replay-x", wait_s=5.0) == "handle of a2cper-replay-x"
    assert calls["a2cper-replay-x"] == 4
    with pytest.raises(ValueError, match="Failed to look up actor with name 'never'"):
        actors.named_actor("never", wait_s=0.1)
    assert calls["never"] >= 2  # it tried again before giving up
