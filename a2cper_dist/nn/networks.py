"""Actor and Q-critic networks with a feature-token self-attention encoder.

No Ray here. Shapes are written as ``[B, ...]`` (batch first).
"""

from __future__ import annotations

import math

import torch
from torch import nn


class FeatureTokenizer(nn.Module):
    """Turns a flat observation into one token per feature (paper's ``fc1``).

    ``token_i = x_i * w_i + b_i``: ``w_i`` and ``b_i`` are learned per feature,
    so ``b_i`` doubles as the token's positional embedding and attention can
    tell features apart.
    """

    def __init__(self, num_features: int, d_model: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_features, d_model))
        self.bias = nn.Parameter(torch.empty(num_features, d_model))
        nn.init.normal_(self.weight, std=1.0 / math.sqrt(d_model))
        nn.init.normal_(self.bias, std=1.0 / math.sqrt(d_model))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B, F] -> [B, F, d_model]."""
        return x.unsqueeze(-1) * self.weight + self.bias


class SelfAttention(nn.Module):
    """Multi-head scaled dot-product self-attention, Xavier-initialised (paper eq. 2-3).

    ``softmax((X Wq)(X Wk)^T / sqrt(d_k)) (X Wv)`` per head, then an output
    projection. The products are broadcast multiply-and-sum rather than
    batched matmuls: with a handful of tokens that is faster on a CPU.
    """

    def __init__(self, d_model: int, num_heads: int) -> None:
        super().__init__()
        if d_model % num_heads:
            raise ValueError(f"d_model={d_model} is not divisible by num_heads={num_heads}")
        self.num_heads = num_heads
        self.head_dim = d_model // num_heads
        self.scale = 1.0 / math.sqrt(self.head_dim)
        self.query = nn.Linear(d_model, d_model)
        self.key = nn.Linear(d_model, d_model)
        self.value = nn.Linear(d_model, d_model)
        self.out = nn.Linear(d_model, d_model)
        for layer in (self.query, self.key, self.value, self.out):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)

    def forward(self, x: torch.Tensor, return_weights: bool = False):
        """[B, T, D] -> [B, T, D] (and the weights [B, H, T, T] if asked)."""
        b, t, d = x.shape
        h, dh = self.num_heads, self.head_dim
        q = self.query(x).view(b, t, 1, h, dh)
        k = self.key(x).view(b, 1, t, h, dh)
        v = self.value(x).view(b, 1, t, h, dh)
        weights = ((q * k).sum(-1) * self.scale).softmax(dim=2)  # [B, T_query, T_key, H]
        y = (weights.unsqueeze(-1) * v).sum(2).reshape(b, t, d)
        y = self.out(y)
        return (y, weights.permute(0, 3, 1, 2)) if return_weights else y


class AttentionEncoder(nn.Module):
    """Tokens -> self-attention -> residual + LayerNorm -> mean pool -> MLP."""

    def __init__(self, num_features: int, d_model: int, num_heads: int, hidden: int) -> None:
        super().__init__()
        if num_features < 2:
            raise ValueError("attention needs at least two tokens; use encoder 'mlp' for 1-d observations")
        self.tokens = FeatureTokenizer(num_features, d_model)
        self.attention = SelfAttention(d_model, num_heads)
        self.norm = nn.LayerNorm(d_model)
        self.head = nn.Sequential(nn.Linear(d_model, hidden), nn.ReLU())
        self.out_dim = hidden

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B, F] -> [B, hidden]."""
        t = self.tokens(x)
        t = self.norm(t + self.attention(t))
        return self.head(t.mean(dim=1))

    def attention_weights(self, x: torch.Tensor) -> torch.Tensor:
        """[B, F] -> [B, H, F, F], for inspection and tests."""
        _, w = self.attention(self.tokens(x), return_weights=True)
        return w


class MLPEncoder(nn.Module):
    """The "without attention" ablation: a two-layer MLP."""

    def __init__(self, num_features: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(num_features, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.out_dim = hidden

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def make_encoder(kind: str, num_features: int, d_model: int, num_heads: int, hidden: int) -> nn.Module:
    if kind == "attention":
        return AttentionEncoder(num_features, d_model, num_heads, hidden)
    if kind == "mlp":
        return MLPEncoder(num_features, hidden)
    raise ValueError(f"unknown encoder {kind!r}; expected 'attention' or 'mlp'")


class DiscreteHead(nn.Module):
    """An encoder followed by one linear output per action."""

    def __init__(self, encoder: nn.Module, num_actions: int, out_gain: float) -> None:
        super().__init__()
        self.encoder = encoder
        self.out = nn.Linear(encoder.out_dim, num_actions)
        nn.init.orthogonal_(self.out.weight, gain=out_gain)
        nn.init.zeros_(self.out.bias)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """[B, F] -> [B, A]."""
        return self.out(self.encoder(obs))


class Actor(DiscreteHead):
    """pi(a|s): returns logits [B, A]."""

    def __init__(self, encoder: nn.Module, num_actions: int) -> None:
        super().__init__(encoder, num_actions, out_gain=0.01)


class QCritic(DiscreteHead):
    """Q(s, .): returns one value per action [B, A]."""

    def __init__(self, encoder: nn.Module, num_actions: int) -> None:
        super().__init__(encoder, num_actions, out_gain=1.0)


class ValueCritic(nn.Module):
    """V(s): an encoder followed by one linear output; returns [B]."""

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.head = DiscreteHead(encoder, 1, out_gain=1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """[B, F] -> [B]."""
        return self.head(obs).squeeze(-1)
