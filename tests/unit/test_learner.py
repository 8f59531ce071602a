"""The Learner on hand-made batches: priorities, target updates, publishing, and that it learns."""

import copy

import numpy as np
import pytest
import torch

from a2cper_dist import config
from a2cper_dist.runtime.learner import Learner
from a2cper_dist.runtime.types import SampledBatch, TransitionBatch


def make_batch(k: int, b: int, seed: int = 0, terminated: float = 0.0) -> SampledBatch:
    rng = np.random.default_rng(seed)
    data = TransitionBatch(
        obs=rng.standard_normal((k, b, 4)).astype(np.float32), action=rng.integers(0, 2, (k, b)),
        reward=rng.standard_normal((k, b)).astype(np.float32),
        next_obs=rng.standard_normal((k, b, 4)).astype(np.float32),
        discount=np.full((k, b), 0.9, np.float32), terminated=np.full((k, b), terminated, np.float32),
        behaviour_probs=np.full((k, b, 2), 0.5, np.float32))
    return SampledBatch(data, np.zeros((k, b), np.int64), np.zeros((k, b), np.int64), np.ones((k, b), np.float32))


def learner(*overrides: str) -> Learner:
    return Learner(config.load(None, ["learner.device=cpu", *overrides]), obs_dim=4, num_actions=2)


def test_priorities_are_td_errors_before_the_update():
    lr = learner("replay.alpha=0.5", "replay.eps=0.01")
    sampled = make_batch(1, 16)
    d = sampled.data
    with torch.no_grad():
        obs, nxt = torch.tensor(d.obs[0]), torch.tensor(d.next_obs[0])
        v_next = (lr.algo.target_actor(nxt).softmax(-1) * lr.algo.target_critic(nxt)).sum(-1).numpy()
        q_a = lr.algo.critic(obs).numpy()[np.arange(16), d.action[0]]
    delta = d.reward[0] + 0.9 * v_next - q_a
    prios = lr.update(sampled)
    np.testing.assert_allclose(prios[0], (np.abs(delta) + 0.01) ** 0.5, rtol=1e-5)


def test_targets_move_by_tau_on_their_period():
    lr = learner("learner.tau=0.25", "learner.target_update_period=2")
    before = [p.detach().clone() for p in lr.algo.target_critic.parameters()]
    lr.update(make_batch(1, 8))
    assert all(torch.equal(a, b) for a, b in zip(before, lr.algo.target_critic.parameters()))  # 1 update: not yet
    lr.update(make_batch(1, 8, seed=1))
    online = list(lr.algo.critic.parameters())
    for old, new, cur in zip(before, lr.algo.target_critic.parameters(), online):
        torch.testing.assert_close(new, 0.25 * cur.detach() + 0.75 * old)


@pytest.mark.parametrize("period", [1, 2, 4])
def test_one_call_of_k_batches_equals_k_calls_of_one(period):
    # Small steps keep float rounding (4B rows summed in another order) from growing through Adam.
    a = learner(f"learner.target_update_period={period}", "learner.tau=0.1", "learner.actor_lr=1e-4",
                "learner.critic_lr=1e-4")
    b = copy.deepcopy(a)
    sampled = make_batch(4, 8)
    prios_a = a.update(sampled)
    prios_b = np.concatenate([b.update(SampledBatch(TransitionBatch(*(x[k : k + 1] for x in sampled.data)),
                                                    sampled.indices[k : k + 1], sampled.generations[k : k + 1],
                                                    sampled.weights[k : k + 1])) for k in range(4)])
    # Equal up to float rounding: one pass over 4B rows sums in another order than four passes over B.
    np.testing.assert_allclose(prios_a, prios_b, rtol=1e-4, atol=1e-5)
    for p, q in zip(a.algo.critic.parameters(), b.algo.critic.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-4)
    assert a.updates == b.updates == 4


def test_critic_fits_terminal_rewards():
    lr = learner("learner.critic_lr=0.01", "replay.alpha=1", "replay.eps=0.000001")
    sampled = make_batch(4, 32, terminated=1.0)  # target = reward exactly
    first = lr.update(sampled).mean()
    for _ in range(100):
        last = lr.update(sampled).mean()
    assert last < 0.25 * first


def test_publish_counts_versions():
    lr = learner("learner.publish_every=3")
    w0 = lr.publish()
    assert (w0.version, w0.updates) == (1, 0)
    before = lr.updates
    lr.update(make_batch(3, 4))
    assert lr.should_publish(before)
    w1 = lr.publish()
    assert (w1.version, w1.updates) == (2, 3)
    assert set(w1.state) == set(lr.algo.actor.state_dict())
    assert not lr.should_publish(lr.updates)


@pytest.mark.parametrize("algo", ["a2cper", "dqn", "ac", "acer", "reinforce"])
def test_the_drivers_initial_weights_are_the_learners_first_publication(algo):
    """What a fresh run's workers act with before the learner has started (``initial_weights``, built in the driver)
    is the network the learner then publishes first, array for array, and the driver's own torch RNG is untouched."""
    from a2cper_dist.runtime.learner import initial_weights

    cfg = config.load(None, ["learner.device=cpu", f"run.algo={algo}", "run.seed=3"])
    torch.manual_seed(123)
    initial = initial_weights(cfg, obs_dim=4, num_actions=2)
    after = torch.rand(3)
    torch.manual_seed(123)
    assert torch.equal(after, torch.rand(3))
    first = Learner(cfg, obs_dim=4, num_actions=2).publish()
    assert (initial.version, initial.published_at, first.version) == (0, 0.0, 1)
    for ours, theirs in ((initial.state, first.state), (initial.acting or {}, first.acting or {})):
        assert set(ours) == set(theirs) and ours
        for key in ours:
            np.testing.assert_array_equal(ours[key], theirs[key], err_msg=key)
    other = initial_weights(config.load(None, ["learner.device=cpu", f"run.algo={algo}", "run.seed=4"]), 4, 2)
    assert any(not np.array_equal(other.state[k], initial.state[k]) for k in initial.state)  # the seed decides
