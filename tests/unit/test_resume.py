"""Stop a run, resume it: the restored learner and replay equal, exactly, what the first run held."""

import numpy as np
import torch

from a2cper_dist import config
from a2cper_dist.backends import InProcessBackend, Resume
from a2cper_dist.checkpoint import latest_checkpoint
from a2cper_dist.driver import Driver
from a2cper_dist.envs import check_env


def test_resume_restores_counters_replay_networks_and_optimizer_exactly(tmp_path):
    cfg = config.load(None, ["run.in_process=true", "run.total_env_steps=3000", "run.early_stop=false",
                             "eval.every_env_steps=1500", "eval.episodes=2", "replay.min_size=500"])
    info = check_env(cfg.run.env_id)
    held = {}
    Driver(cfg, info, tmp_path, echo=lambda line: None, on_poll=lambda backend, snap: held.update(b=backend)).run()
    first = held["b"]  # the final checkpoint was taken from this backend after its last update
    ck = latest_checkpoint(tmp_path / "checkpoints", cfg.checkpoint.max_bytes)
    assert ck.driver["env_steps"] >= 3000 and ck.driver["resumes"] == 0
    second = InProcessBackend(cfg, info, Resume(ck.learner, ck.replay, ck.driver["env_steps"], 1))
    a, b = first.learner, second.learner
    assert a.updates == b.updates
    assert b.weights_version == a.weights_version + 1  # the resumed backend publishes its restored actor once
    for name in ("actor", "critic", "target_actor", "target_critic"):
        sa, sb = a.algo.networks[name].state_dict(), b.algo.networks[name].state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa), name
    oa, ob = a.algo.optimizer.state_dict(), b.algo.optimizer.state_dict()
    assert oa["steps"] == ob["steps"] == a.updates
    assert all(torch.equal(oa[k], ob[k]) for k in ("exp_avg", "exp_avg_sq"))
    ra, rb = first.replay, second.replay
    assert (ra.inserted, ra.sampled, ra.limiter.inserts, ra.limiter.updates) == \
        (rb.inserted, rb.sampled, rb.limiter.inserts, rb.limiter.updates)
    for x, y in zip(ra.storage, rb.storage):
        np.testing.assert_array_equal(x[: ra.size], y[: rb.size])
    np.testing.assert_array_equal(ra.tree.nodes, rb.tree.nodes)  # every priority and every sum
    assert ra.max_priority == rb.max_priority and ra.beta == rb.beta
    # The resumed run's workers start from other env seeds and a budget of what is left.
    assert second.budgets == [0, 0] and second.workers[0].seed != first.workers[0].seed
