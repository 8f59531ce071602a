"""The acting path (numpy, from the stack's constants) against the torch modules it stands for."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from a2cper_dist.config import NetworkConfig
from a2cper_dist.nn.policy import ActingPolicy, build_actor, build_critic, state_to_numpy


@pytest.mark.parametrize("encoder", ["attention", "mlp"])
@pytest.mark.parametrize("features, actions, heads", [(4, 2, 4), (6, 3, 2)])
def test_numpy_outputs_equal_the_module(encoder: str, features: int, actions: int, heads: int) -> None:
    torch.manual_seed(features)
    net = NetworkConfig(encoder=encoder, d_model=16, num_heads=heads, hidden=24)
    for build in (build_actor, build_critic):
        module = build(net, features, actions)
        x = (np.random.default_rng(0).standard_normal((9, features)) * 2).astype(np.float32)
        with torch.no_grad():
            want = module(torch.from_numpy(x)).numpy()
        policy = ActingPolicy(module, seed=0)
        np.testing.assert_allclose(policy.outputs(x), want, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(policy.probs(x), torch.from_numpy(want).double().softmax(-1).numpy(), atol=1e-5)
        assert (policy.greedy(x) == want.argmax(-1)).all()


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
    policy = ActingPolicy(module, seed=0, probs_fn=lambda q: torch.nn.functional.one_hot(q.argmax(-1), 3).float())
    x = np.random.default_rng(2).standard_normal((6, 4)).astype(np.float32)
    p = policy.probs(x)
    assert (p.argmax(-1) == policy.greedy(x)).all() and np.allclose(p.sum(-1), 1.0)
    actions, mu = policy.sample(x)
    assert (actions == policy.greedy(x)).all() and mu.dtype == np.float32
