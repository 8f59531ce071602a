"""Encoders, actor and Q-critic: shapes, attention weights, initialisation, argument checks."""

from __future__ import annotations

import math

import pytest
import torch

from a2cper_dist import config
from a2cper_dist.config import ConfigError
from a2cper_dist.nn import policy
from a2cper_dist.nn.networks import (
    Actor,
    AttentionEncoder,
    FeatureTokenizer,
    GroupTokenizer,
    MLPEncoder,
    QCritic,
    SelfAttention,
    group_size,
    make_encoder,
)

torch.set_num_threads(1)


@pytest.mark.parametrize("kind", ["attention", "mlp"])
@pytest.mark.parametrize("num_features, num_actions", [(4, 2), (6, 3), (2, 5)])
def test_actor_and_critic_output_shapes(kind: str, num_features: int, num_actions: int) -> None:
    torch.manual_seed(0)
    x = torch.randn(7, num_features)
    actor = Actor(make_encoder(kind, num_features, d_model=16, num_heads=4, hidden=24), num_actions)
    critic = QCritic(make_encoder(kind, num_features, d_model=16, num_heads=4, hidden=24), num_actions)
    logits, q = actor(x), critic(x)
    assert logits.shape == (7, num_actions) and q.shape == (7, num_actions)
    assert torch.isfinite(logits).all() and torch.isfinite(q).all()
    assert actor.encoder.out_dim == 24
    # Outputs depend on the input (not a constant network).
    assert not torch.allclose(q[0], q[1])


def test_make_encoder_kinds() -> None:
    assert isinstance(make_encoder("attention", 4, 8, 2, 16), AttentionEncoder)
    assert isinstance(make_encoder("mlp", 4, 8, 2, 16), MLPEncoder)
    with pytest.raises(ValueError, match="unknown encoder"):
        make_encoder("transformer", 4, 8, 2, 16)


def test_attention_encoder_output_shape() -> None:
    enc = AttentionEncoder(5, d_model=8, num_heads=2, hidden=12)
    assert enc(torch.randn(3, 5)).shape == (3, 12)


def test_attention_weights_are_distributions_that_vary() -> None:
    torch.manual_seed(0)
    f, h = 4, 4
    enc = AttentionEncoder(f, d_model=32, num_heads=h, hidden=16)
    x = torch.randn(16, f) * 2.0
    w = enc.attention_weights(x)
    assert w.shape == (16, h, f, f)  # [B, H, T_query, T_key]
    assert (w >= 0).all()
    torch.testing.assert_close(w.sum(dim=-1), torch.ones(16, h, f))  # a distribution over keys
    uniform = 1.0 / f
    # Not degenerate: weights are far from the constant 1/T ...
    assert (w - uniform).abs().max() > 0.1
    # ... differ between query tokens of one input and head ...
    assert (w[:, :, 0, :] - w[:, :, 1, :]).abs().max() > 0.05
    # ... and between inputs.
    assert (w[0] - w[1]).abs().max() > 0.05
    assert w.std(dim=0).mean() > 0.01


def test_attention_weights_match_manual_softmax() -> None:
    torch.manual_seed(1)
    att = SelfAttention(d_model=4, num_heads=2)
    x = torch.randn(1, 3, 4)
    _, w = att(x, return_weights=True)
    q, k = att.query(x)[0], att.key(x)[0]  # [T, D]
    for head in range(2):
        sl = slice(2 * head, 2 * head + 2)
        scores = q[:, sl] @ k[:, sl].T / math.sqrt(2)
        torch.testing.assert_close(w[0, head], scores.softmax(dim=-1))


def test_self_attention_output_matches_manual_computation() -> None:
    torch.manual_seed(2)
    att = SelfAttention(d_model=6, num_heads=3)
    x = torch.randn(2, 4, 6)
    y = att(x)
    q, k, v = att.query(x), att.key(x), att.value(x)
    heads = []
    for head in range(3):
        sl = slice(2 * head, 2 * head + 2)
        a = (q[..., sl] @ k[..., sl].transpose(1, 2) / math.sqrt(2)).softmax(-1)
        heads.append(a @ v[..., sl])
    torch.testing.assert_close(y, att.out(torch.cat(heads, dim=-1)))


def test_xavier_init_bounds_of_projections() -> None:
    torch.manual_seed(0)
    d = 32
    att = SelfAttention(d_model=d, num_heads=4)
    bound = math.sqrt(6.0 / (d + d))  # xavier_uniform, gain 1, fan_in = fan_out = d
    for layer in (att.query, att.key, att.value):
        w = layer.weight
        assert w.abs().max() <= bound
        # Uniform on [-bound, bound]: its extremes reach close to the bound, and its std is bound/sqrt(3).
        assert w.abs().max() > 0.95 * bound
        assert w.std().item() == pytest.approx(bound / math.sqrt(3), rel=0.1)
        assert torch.count_nonzero(layer.bias) == 0
    # Not PyTorch's default Linear init (kaiming uniform, bound 1/sqrt(fan_in) = 0.177 < 0.306).
    assert att.query.weight.abs().max() > 1.0 / math.sqrt(d)


def test_encoder_rejects_fewer_than_two_features() -> None:
    with pytest.raises(ValueError, match="two tokens"):
        AttentionEncoder(1, d_model=8, num_heads=2, hidden=8)
    with pytest.raises(ValueError):
        make_encoder("attention", 1, 8, 2, 8)
    MLPEncoder(1, 8)  # the mlp encoder is the way for 1-d observations


def test_num_heads_must_divide_d_model() -> None:
    with pytest.raises(ValueError, match="divisible"):
        SelfAttention(d_model=10, num_heads=4)
    with pytest.raises(ValueError):
        AttentionEncoder(4, d_model=10, num_heads=3, hidden=8)


def test_actor_initial_policy_is_near_uniform() -> None:
    torch.manual_seed(0)
    actor = Actor(make_encoder("attention", 4, 16, 4, 32), 3)
    probs = actor(torch.randn(10, 4)).softmax(-1)
    # Output gain 0.01: logits are tiny, so pi is close to uniform at the start.
    assert (probs - 1 / 3).abs().max() < 0.02
    assert torch.count_nonzero(actor.out.bias) == 0


def test_gradients_reach_attention_parameters() -> None:
    torch.manual_seed(0)
    critic = QCritic(make_encoder("attention", 4, 8, 2, 16), 2)
    critic(torch.randn(5, 4)).sum().backward()
    enc = critic.encoder
    for p in (enc.attention.query.weight, enc.attention.key.weight, enc.tokens.weight, enc.tokens.bias):
        assert p.grad is not None and p.grad.abs().sum() > 0


# --- wide observations: grouped tokens, and what a shape needs ------------------------------


def test_wide_observations_get_one_token_per_group_of_neighbouring_features() -> None:
    torch.manual_seed(0)
    enc = make_encoder("attention", 13, 8, 2, 16, max_tokens=4)
    assert isinstance(enc.tokens, GroupTokenizer)
    assert (enc.tokens.group_size, enc.tokens.num_tokens) == (4, 4)  # 13 features in groups of 4, the last padded
    x = torch.randn(3, 13)
    t = enc.tokens(x)
    padded = torch.cat([x, torch.zeros(3, 3)], 1)
    want = torch.stack([padded[:, 4 * i:4 * i + 4] @ enc.tokens.proj[i] + enc.tokens.bias[i] for i in range(4)], 1)
    torch.testing.assert_close(t, want)
    assert enc.attention_weights(x).shape == (3, 2, 4, 4)
    assert isinstance(make_encoder("attention", 4, 8, 2, 16, max_tokens=4).tokens, FeatureTokenizer)
    assert [group_size(f, 16) for f in (16, 17, 64, 4096)] == [1, 2, 4, 256]


def test_the_planned_memory_grows_at_most_linearly_in_the_features_beyond_max_tokens() -> None:
    cfg = config.load(None, [])
    learner = {f: policy.planned_bytes(cfg, f, 2)["learner"] for f in (4, 64, 256, 4096)}
    assert learner[4096] < 20 * learner[256] < 20 * 8 * learner[64]  # 16x the features: under 20x the bytes
    bilinear_at_64 = 4 * (65 ** 2 * 64 ** 2 * cfg.network.num_heads)  # what one copy of the old coefficients took
    assert learner[64] < bilinear_at_64 / 4


def test_a_shape_that_cannot_fit_is_refused_in_one_line() -> None:
    cfg = config.load(None, ["network.max_tokens=4096", "network.d_model=256"])
    with pytest.raises(ConfigError) as err:
        policy.check_network(cfg, 4096, 2, available=16 * 2 ** 30)
    message = str(err.value)
    assert "\n" not in message and "4096 observation features" in message and "network.max_tokens" in message
    policy.check_network(config.load(None, []), 4096, 2, available=16 * 2 ** 30)  # grouped tokens: it fits
    policy.check_network(config.load(None, []), 4, 2, available=16 * 2 ** 30)
    with pytest.raises(ConfigError, match="single observation feature"):
        policy.check_network(config.load(None, []), 1, 2, available=16 * 2 ** 30)
    policy.check_network(config.load(None, ["network.encoder=mlp"]), 1, 2, available=16 * 2 ** 30)
