"""Actor and Q-critic networks with a self-attention encoder over feature, group, embedding or image-cell tokens.

No Ray here. Shapes are written as ``[B, ...]`` (batch first).
"""

from __future__ import annotations

import math
from typing import cast

import torch
from torch import nn

from a2cper_dist.nn.features import Features, Image, cardinalities, image_of

__all__ = ["Features", "Image", "cardinalities", "image_of"]  # re-exported: the networks take them

STEM_CHANNELS = 16
"""Channels of the image stem's first (3x3) convolution."""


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


class EmbeddingTokenizer(nn.Module):
    """One token per categorical feature: ``token_k = embed[x_k] + pos_k`` (a learned embedding of its value,
    plus the position of the component), instead of a one-hot with one token per value."""

    def __init__(self, cards: tuple[int, ...], d_model: int) -> None:
        super().__init__()
        self.embed = nn.Parameter(torch.empty(sum(cards), d_model))
        self.pos = nn.Parameter(torch.empty(len(cards), d_model))
        nn.init.normal_(self.embed, std=1.0)
        nn.init.normal_(self.pos, std=1.0 / math.sqrt(d_model))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B, K] rows of the table (as floats) -> [B, K, d_model]."""
        return self.embed[x.long()] + self.pos


class CategoricalLinear(nn.Module):
    """``nn.Linear`` over the one-hot of categorical features, as a sum of embedding rows (the mlp encoder's first
    layer for ``Features`` with cardinalities): [B, K] -> [B, out]."""

    def __init__(self, cards: tuple[int, ...], out: int) -> None:
        super().__init__()
        self.embed = nn.Parameter(torch.empty(sum(cards), out))
        self.bias = nn.Parameter(torch.zeros(out))
        nn.init.normal_(self.embed, std=1.0 / math.sqrt(len(cards)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.embed[x.long()].sum(1) + self.bias


class GroupTokenizer(nn.Module):
    """Turns a wide flat observation into one token per group of ``group_size`` neighbouring features.

    ``token_t = x[t S : (t + 1) S] W_t + b_t`` (a linear projection of each group, the last one padded
    with zeros), so the token count stays ``ceil(F / S)`` however wide the observation is, and
    ``b_t`` doubles as the token's positional embedding.
    """

    def __init__(self, num_features: int, group_size: int, d_model: int) -> None:
        super().__init__()
        self.group_size = group_size
        self.num_tokens = -(-num_features // group_size)
        self.proj = nn.Parameter(torch.empty(self.num_tokens, group_size, d_model))
        self.bias = nn.Parameter(torch.empty(self.num_tokens, d_model))
        nn.init.normal_(self.proj, std=1.0 / math.sqrt(d_model * group_size))
        nn.init.normal_(self.bias, std=1.0 / math.sqrt(d_model))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B, F] -> [B, T, d_model]."""
        b, f = x.shape
        groups = nn.functional.pad(x, (0, self.num_tokens * self.group_size - f)).view(b, self.num_tokens, -1)
        return torch.einsum("bts,tsd->btd", groups, self.proj) + self.bias


def group_size(num_features: int, max_tokens: int) -> int:
    """Features per token: 1 up to ``max_tokens`` features, else the fewest that keep at most ``max_tokens`` tokens."""
    return 1 if num_features <= max_tokens else -(-num_features // max_tokens)


def patch_size(height: int, width: int, max_cells: int) -> int:
    """The smallest patch (and stride) of the stem's second convolution whose grid has at most ``max_cells`` cells."""
    p = 1
    while -(-height // p) * -(-width // p) > max_cells:
        p += 1
    return p


def image_nchw(x: torch.Tensor, image: Image) -> torch.Tensor:
    """[B, H*W*C] rows of an image (uint8, in its layout) -> [B, C, H, W] float32 ``value * scale``."""
    b = x.shape[0]
    x = x.to(torch.float32) * image.scale
    if image.layout == "hwc":
        return x.view(b, image.height, image.width, image.channels).permute(0, 3, 1, 2)
    return x.view(b, image.channels, image.height, image.width)


class ConvTokenizer(nn.Module):
    """Turns an image into one token per cell of a small feature map: a convolutional stem.

    A 3x3 convolution (``STEM_CHANNELS``, stride 1, zero padding 1: every cell sees its neighbours
    at full resolution), ReLU, then a ``p x p`` convolution of stride ``p`` to ``d_model`` channels
    (``p = patch_size``: the fewest cells up to ``max_cells``; the image is zero-padded at its
    bottom and right to a multiple of ``p``). Cell ``(i, j)`` of that map, plus its learned
    position embedding ``pos[i * gw + j]``, is token ``i * gw + j``: attention weighs the image's
    regions against each other, and its weights map back onto the frame.
    """

    def __init__(self, image: Image, d_model: int, max_cells: int) -> None:
        super().__init__()
        self.image = image
        self.patch = patch_size(image.height, image.width, max_cells)
        self.grid = (-(-image.height // self.patch), -(-image.width // self.patch))
        self.conv = nn.Conv2d(image.channels, STEM_CHANNELS, 3, padding=1)
        self.patches = nn.Conv2d(STEM_CHANNELS, d_model, self.patch, stride=self.patch)
        self.pos = nn.Parameter(torch.empty(self.grid[0] * self.grid[1], d_model))
        nn.init.normal_(self.pos, std=1.0 / math.sqrt(d_model))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """[B, H*W*C] -> [B, gh*gw, d_model]."""
        y = torch.relu(self.conv(image_nchw(x, self.image)))
        (gh, gw), p = self.grid, self.patch
        y = nn.functional.pad(y, (0, gw * p - self.image.width, 0, gh * p - self.image.height))
        return self.patches(y).flatten(2).transpose(1, 2) + self.pos


class SelfAttention(nn.Module):
    """Multi-head scaled dot-product self-attention, Xavier-initialised (paper eq. 2-3).

    ``softmax((X Wq)(X Wk)^T / sqrt(d_k)) (X Wv)`` per head, then an output projection. This
    module is the definition of the maths: the learner's and the workers' fast forms
    (``nn/forms.py``) are derived from its parameters and checked against it
    (``tests/unit/test_attention_forms.py``).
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
        """[B, T, D] -> [B, T, D] (and the weights [B, H, T_query, T_key] if asked)."""
        b, t, d = x.shape
        h, dh = self.num_heads, self.head_dim
        q, k, v = (proj(x).view(b, t, h, dh).transpose(1, 2) for proj in (self.query, self.key, self.value))
        weights = (q @ k.transpose(-1, -2) * self.scale).softmax(dim=-1)  # [B, H, T_query, T_key]
        y = self.out((weights @ v).transpose(1, 2).reshape(b, t, d))
        return (y, weights) if return_weights else y


class AttentionEncoder(nn.Module):
    """Tokens -> self-attention -> residual + LayerNorm -> mean pool -> MLP.

    One token per feature up to ``max_tokens`` features (``FeatureTokenizer``); beyond, one token
    per group of neighbouring features (``GroupTokenizer``), so the cost stays bounded in F.
    Categorical features (``Features`` with cardinalities) get one embedded token each
    (``EmbeddingTokenizer``); a single one (a ``Discrete`` observation) is one token, whose
    attention is trivially 1: its embedding, values and head carry what the state means. An
    image (``Features.image``) gets one token per cell of a convolutional stem's feature map
    (``ConvTokenizer``, at most ``image_tokens`` cells).
    """

    def __init__(self, num_features: int, d_model: int, num_heads: int, hidden: int, max_tokens: int = 8,
                 image_tokens: int = 36) -> None:
        super().__init__()
        cards = cardinalities(num_features)
        self.image = image_of(num_features)
        if num_features < 2 and not cards:
            raise ValueError("attention needs at least two tokens; use encoder 'mlp' for 1-d observations")
        if max_tokens < 2:
            raise ValueError(f"max_tokens={max_tokens}: attention needs at least two tokens")
        size = group_size(num_features, max_tokens)
        if self.image is not None:
            self.tokens: nn.Module = ConvTokenizer(self.image, d_model, image_tokens)
        elif cards:
            self.tokens = EmbeddingTokenizer(cards, d_model)
        else:
            self.tokens = FeatureTokenizer(num_features, d_model) if size == 1 else GroupTokenizer(
                num_features, size, d_model)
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
        """[B, F] -> [B, H, T, T] (T tokens: F, or the groups), the reference for the fast forms' maps."""
        _, w = self.attention(self.tokens(x), return_weights=True)
        return w


class MLPEncoder(nn.Module):
    """The "without attention" ablation: a two-layer MLP (an image's values flattened, scaled, no stem)."""

    def __init__(self, num_features: int, hidden: int) -> None:
        super().__init__()
        cards = cardinalities(num_features)
        self.image = image_of(num_features)
        first = CategoricalLinear(cards, hidden) if cards else nn.Linear(num_features, hidden)
        self.net = nn.Sequential(first, nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.out_dim = hidden

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.image is not None:
            x = x.to(torch.float32) * self.image.scale
        return self.net(x)


def make_encoder(kind: str, num_features: int, d_model: int, num_heads: int, hidden: int,
                 max_tokens: int = 8, image_tokens: int = 36) -> nn.Module:
    if kind == "attention":
        return AttentionEncoder(num_features, d_model, num_heads, hidden, max_tokens, image_tokens)
    if kind == "mlp":
        return MLPEncoder(num_features, hidden)
    raise ValueError(f"unknown encoder {kind!r}; expected 'attention' or 'mlp'")


class DiscreteHead(nn.Module):
    """An encoder followed by one linear output per action."""

    def __init__(self, encoder: nn.Module, num_actions: int, out_gain: float) -> None:
        super().__init__()
        self.encoder = encoder
        self.out = nn.Linear(cast(int, encoder.out_dim), num_actions)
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
