"""NaN and infinite data: rejected and counted, never learned from."""

import numpy as np
import pytest
import torch

import tests.hostile_envs  # noqa: F401  (registers the envs)
from a2cper_dist import config
from a2cper_dist.replay import PrioritizedReplay
from a2cper_dist.runtime.learner import Learner
from a2cper_dist.runtime.worker import EnvWorker
from tests.unit.test_learner import make_batch


def test_worker_rejects_and_counts_non_finite_transitions():
    cfg = config.load(None, ["run.env_id=NaNCartPole-v0", "worker.envs_per_worker=2", "worker.chunk_size=8"])
    w = EnvWorker(cfg, 0)
    for _ in range(200):
        w.step()
    chunks = w.take_chunks()
    data = [c for c in chunks]
    assert data, "finite transitions still flow"
    for c in data:
        assert np.isfinite(c.obs).all() and np.isfinite(c.next_obs).all() and np.isfinite(c.reward).all()
    stats = w.stats()
    assert stats.rejected > 0
    # Every valid step yields one transition: kept (chunks + pending + in the builder) + rejected.
    kept = sum(len(c) for c in data) + w.pending_len + int(w.builder.count.sum())
    assert kept + stats.rejected == w.env_steps


def test_learner_skips_a_non_finite_update_and_replay_drops_its_priorities():
    cfg = config.load(None, ["learner.device=cpu", "replay.capacity=64", "replay.min_size=16",
                             "learner.batch_size=16"])
    lr = Learner(cfg, obs_dim=4, num_actions=2)
    sampled = make_batch(1, 16)
    sampled.data.reward[0, 3] = np.nan
    before = [p.detach().clone() for p in [*lr.algo.actor.parameters(), *lr.algo.critic.parameters()]]
    prios = lr.update(sampled)
    after = [*lr.algo.actor.parameters(), *lr.algo.critic.parameters()]
    assert all(torch.equal(a, b) for a, b in zip(before, after)), "a NaN loss must not change any weight"
    assert lr.updates == 0 and lr.skipped_updates == 1
    assert np.isnan(prios).all()
    replay = PrioritizedReplay(cfg.replay, 4, 2, 16, 0.5, 1000)
    replay.add(type(sampled.data)(*(a[0] for a in sampled.data)))
    total = replay.tree.total
    assert replay.update_priorities(np.arange(16), np.arange(16), prios[0]) == 0
    assert replay.tree.total == total and replay.stale_updates == 16


@pytest.mark.parametrize("max_grad_norm", [0.0, 10.0])
@pytest.mark.parametrize("algo", ["dqn", "ac", "reinforce"])
def test_a_finite_loss_with_an_infinite_gradient_is_skipped(algo, max_grad_norm):
    cfg = config.load(None, [f"run.algo={algo}", "learner.device=cpu", f"learner.max_grad_norm={max_grad_norm}"])
    lr = Learner(cfg, obs_dim=4, num_actions=2)
    params = [p for group in lr.algo.param_groups for p in group]
    before = [p.detach().clone() for p in params]
    loss = torch.sqrt((params[0] - params[0].detach()).sum())  # sqrt at 0: the loss is 0, its gradient +inf
    assert torch.isfinite(loss)
    assert lr.algo.apply(loss) is False
    assert all(torch.equal(p, b) for p, b in zip(params, before)), "an infinite gradient must not change any weight"
    assert all(p.grad is None for p in params)
