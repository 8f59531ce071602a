"""The acting policy around the numpy form: cached constants, probabilities, custom probs_fn.

Its outputs against the modules, form by form, are checked in test_attention_forms.py.
"""

from __future__ import annotations

import numpy as np
import torch

from a2cper_dist.config import NetworkConfig
from a2cper_dist.nn.policy import ActingPolicy, build_actor, build_critic, state_to_numpy


def test_load_replaces_the_cached_constants() -> None:
    net = NetworkConfig()
    a, b = build_actor(net, 4, 2), build_actor(net, 4, 2)
    x = np.random.default_rng(1).standard_normal((5, 4)).astype(np.float32)
    policy = ActingPolicy(a, seed=0)
    before = policy.outputs(x).copy()
    policy.load(state_to_numpy(b))
    with torch.no_grad():
        want = b(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(policy.outputs(x), want, rtol=1e-4, atol=1e-5)
    assert not np.allclose(before, want)


def test_a_custom_probs_fn_sees_the_outputs() -> None:
    module = build_critic(NetworkConfig(encoder="mlp"), 4, 3)
    policy = ActingPolicy(module, seed=0, probs_fn=lambda q: np.eye(3, dtype=np.float32)[q.argmax(-1)])
    x = np.random.default_rng(2).standard_normal((6, 4)).astype(np.float32)
    p = policy.probs(x)
    assert (p.argmax(-1) == policy.greedy(x)).all() and np.allclose(p.sum(-1), 1.0)
    actions, mu = policy.sample(x)
    assert (actions == policy.greedy(x)).all() and mu.dtype == np.float32
