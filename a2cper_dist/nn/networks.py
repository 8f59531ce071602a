"""Actor and Q-critic networks with a self-attention encoder over feature, group, embedding or image-cell tokens.

No Ray here. Shapes are written as ``[B, ...]`` (batch first).
"""

from __future__ import annotations

import math
from typing import cast

import torch
from torch import nn

from a2cper_dist.nn.features import Features, Image, Part, cardinalities, categorical, image_of, parts, stem_images

__all__ = ["Features", "Image", "Part", "cardinalities", "categorical", "image_of", "parts"]  # re-exported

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


def stem_grid(image: Image, max_cells: int) -> tuple[int, int, int]:
    """(rows, columns, patch) of an image's stem cells (``ConvTokenizer``): the grid of ``patch_size`` patches."""
    p = patch_size(image.height, image.width, max_cells)
    return -(-image.height // p), -(-image.width // p), p


def image_nchw(x: torch.Tensor, image: Image) -> torch.Tensor:
    """[B, H*W*C] rows of an image (uint8, in its layout; or a Dict's columns of it, uint8 or float32) -> [B, C, H, W]
    float32 ``value * scale``."""
    b = x.shape[0]
    x = x.to(torch.float32) * image.scale
    if image.layout == "hwc":
        return x.reshape(b, image.height, image.width, image.channels).permute(0, 3, 1, 2)
    return x.reshape(b, image.channels, image.height, image.width)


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
        rows, cols, self.patch = stem_grid(image, max_cells)
        self.grid = (rows, cols)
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


def make_tokenizer(features: int, d_model: int, max_tokens: int, image_tokens: int = 36) -> nn.Module:
    """The tokenizer an observation's features get: embedded categorical tokens (``EmbeddingTokenizer``), one
    token per feature (``FeatureTokenizer``) up to ``max_tokens`` features, one per group beyond
    (``GroupTokenizer``), an image's stem cells (``ConvTokenizer``, at most ``image_tokens``), and for a Dict or
    Tuple observation each part's own (``PartsTokenizer``)."""
    if parts(features):
        return PartsTokenizer(parts(features), d_model, max_tokens, image_tokens)
    image = image_of(features)
    if image is not None:
        return ConvTokenizer(image, d_model, image_tokens)
    cards = cardinalities(features)
    if cards:
        return EmbeddingTokenizer(cards, d_model)
    size = group_size(features, max_tokens)
    return FeatureTokenizer(features, d_model) if size == 1 else GroupTokenizer(features, size, d_model)


def num_tokens(features: int, max_tokens: int, image_tokens: int = 36) -> int:
    """Tokens ``make_tokenizer`` makes of these features."""
    if parts(features):
        return sum(num_tokens(p.features, max_tokens, image_tokens) for p in parts(features))
    image = image_of(features)
    if image is not None:
        rows, cols, _ = stem_grid(image, image_tokens)
        return rows * cols
    if cardinalities(features):
        return int(features)
    return -(-features // group_size(features, max_tokens))


def part_name(index: int, part: Part) -> str:
    """A part's module name, which says where its columns sit: ``p<index>_<offset>_<width>``, so its parameters'
    names alone tell ``forms`` (the learner's, the workers' and the export's) which slice of the row it reads."""
    return f"p{index}_{part.offset}_{part.width}"


class PartsTokenizer(nn.Module):
    """A Dict or Tuple observation's tokens: each part's slice of the row through the tokenizer that part would get
    alone (``make_tokenizer``, at most ``max_tokens`` tokens per part), concatenated, so the attention weighs the parts
    against each other. Every part's tokenizer has biases (positions) of its own, so the attention tells parts and
    their tokens apart. [B, F] -> [B, T, d_model], T the sum of the parts' tokens."""

    def __init__(self, layout: tuple[Part, ...], d_model: int, max_tokens: int, image_tokens: int = 36) -> None:
        super().__init__()
        self.layout = layout
        self.parts = nn.ModuleDict({part_name(i, p): make_tokenizer(p.features, d_model, max_tokens, image_tokens)
                                    for i, p in enumerate(layout)})

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([tok(x[:, p.offset:p.offset + p.width]) for p, tok in zip(self.layout, self.parts.values())],
                         dim=1)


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
    (``ConvTokenizer``, at most ``image_tokens`` cells). A Dict or Tuple observation's parts each
    get their own tokens (``PartsTokenizer``; an image part its stem's cells). ``make_tokenizer`` makes the choice.
    ``image``: what ``forms`` needs to know of the stems (``features.stem_images``).
    """

    def __init__(self, num_features: int, d_model: int, num_heads: int, hidden: int, max_tokens: int = 8,
                 image_tokens: int = 36) -> None:
        super().__init__()
        self.image = stem_images(num_features)
        if num_features < 2 and not categorical(num_features):
            raise ValueError("attention needs at least two tokens; use encoder 'mlp' for 1-d observations")
        if max_tokens < 2:
            raise ValueError(f"max_tokens={max_tokens}: attention needs at least two tokens")
        self.tokens = make_tokenizer(num_features, d_model, max_tokens, image_tokens)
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
        """[B, F] -> [B, H, T, T] (T tokens: F, groups or parts' tokens), the reference for the fast forms' maps."""
        _, w = self.attention(self.tokens(x), return_weights=True)
        return w


class PartsLinear(nn.Module):
    """``nn.Linear`` over a Dict or Tuple observation with categorical parts: each part's first layer on its slice
    (``nn.Linear`` or ``CategoricalLinear``, as alone), summed (the mlp encoder's first layer): [B, F] -> [B, out]."""

    def __init__(self, layout: tuple[Part, ...], out: int) -> None:
        super().__init__()
        self.layout = layout
        self.parts = nn.ModuleDict({part_name(i, p): first_layer(p.features, out) for i, p in enumerate(layout)})

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.stack([layer(x[:, p.offset:p.offset + p.width])
                            for p, layer in zip(self.layout, self.parts.values())]).sum(0)


def first_layer(features: int, out: int) -> nn.Module:
    """The mlp encoder's first layer: one ``nn.Linear`` over real features (all parts real too, as the sum of
    per-part layers is one linear layer), else embedding rows for the categorical ones."""
    layout = parts(features)
    if layout and any(cardinalities(p.features) for p in layout):
        return PartsLinear(layout, out)
    cards = cardinalities(features)
    return CategoricalLinear(cards, out) if cards else nn.Linear(features, out)


class MLPEncoder(nn.Module):
    """The "without attention" ablation: a two-layer MLP (an image's values flattened, scaled, no stem)."""

    def __init__(self, num_features: int, hidden: int) -> None:
        super().__init__()
        self.image = image_of(num_features)
        self.net = nn.Sequential(first_layer(num_features, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU())
        self.out_dim = hidden

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.to(torch.float32)  # a no-op on float rows; a Dict's uint8 row (features.obs_dtype) as its values
        return self.net(x if self.image is None else x * self.image.scale)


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
