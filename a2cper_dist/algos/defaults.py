"""Each algorithm's config defaults, as plain data: ``config`` reads them here, so it imports no algorithm.

Layered above the dataclass defaults and below env files, flags and ``--set`` (``config.load``);
each plug-in in ``a2cper_dist.algos`` points its ``defaults`` at its entry (a test keeps the names equal).
"""

from __future__ import annotations

from typing import Any

ON_POLICY = frozenset({"reinforce", "ac"})
"""The algorithms that learn from fresh data, once, in arrival order (no replay; ``Algorithm.on_policy``)."""

ON_POLICY_LEARNER = {"actor_lr": 1e-3, "critic_lr": 1e-3, "batches_per_call": 1, "publish_every": 1,
                     "max_grad_norm": 0.5, "prefetch": False}

DEFAULTS: dict[str, dict[str, dict[str, Any]]] = {
    "a2cper": {},
    "dqn": {
        "network": {"encoder": "mlp", "hidden": 256},
        "learner": {"critic_lr": 1e-3, "tau": 1.0, "target_update_period": 8},
    },
    "reinforce": {
        "network": {"encoder": "mlp"},
        "learner": {**ON_POLICY_LEARNER, "batch_size": 256},
        "replay": {"rate_tolerance": 2},
        # Its episodes span many weight versions on Ray; adopting new weights at episode ends solved CartPole
        # in the fewest env steps of the three ways (bench/results/staleness-*.json, docs/results.md).
        "baselines": {"staleness": "episode"},
    },
    "ac": {
        "network": {"encoder": "mlp"},
        "learner": {**ON_POLICY_LEARNER, "batch_size": 64},
        "worker": {"n_step": 5},
        "replay": {"rate_tolerance": 2},
    },
    "acer": {
        "network": {"encoder": "mlp"},
        "worker": {"n_step": 1},
        "replay": {"prioritized": False},
    },
}
