"""The encoder's fast forms, derived from ``networks`` and written once for torch and for numpy.

``networks.AttentionEncoder`` (with ``networks.SelfAttention``) is the definition of the maths.
What runs is one of two forms of it, for N networks at once (the learner's actor and critic, or
one acting network with N = 1):

- ``bilinear``: with one token per feature, token ``t_i = x_i w_i + b_i`` is affine in ``x_i``, so
  every score is a bilinear form in ``phi = [x_1 .. x_F, 1]``; one matmul of ``phi phi^T``
  [B, (F+1)^2] with parameter-only coefficients [(F+1)^2, F*F*H] (``bilinear_consts``) gives all
  scores. It has (F+1)^2 F^2 H coefficients: it wins only at a few features.
- ``textbook``: tokens, then ``softmax(Q K^T / sqrt(d_k)) V`` by batched matmuls, stacked over
  the N networks. Its cost grows like F^2 per head (and like F with grouped tokens, which it
  alone takes). It alone takes an image's tokens too: the convolutional stem (``conv_tokens``;
  torch's grouped ``conv2d``, numpy's im2col by ``sliding_window_view`` and one matmul).

``choose_form`` picks the bilinear form up to ``BILINEAR_MAX_TOKENS`` feature tokens (the crossover
``bench.run`` measures), else the textbook one. Every function takes ``xp``, the array namespace
(``TORCH`` for the learner, the ONNX export and the maps; ``NUMPY`` for the workers, where a step's
forward is a few small arrays and torch's per-op dispatch would cost more than the maths), so the
acting form, the learning form and the exported graph are the same code. torch is imported only
where it is used (``TORCH``'s first use, ``prepare``): importing this module does not.
``tests/unit/test_attention_forms.py`` checks each form, in each namespace, against the modules.

Shapes: N = stacked networks, B = batch, F = features, T = tokens, D = d_model, H = heads, A = actions.
Parameters are the modules' state-dict names (encoder names without ``encoder.``), each with a
leading N dimension; ``FUSED`` groups may stand in for their members.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

if TYPE_CHECKING:
    import torch
    from torch.nn import functional as F

from a2cper_dist.nn.features import Image

BILINEAR_MAX_TOKENS = 8
"""Feature tokens up to which the bilinear form is faster than the textbook one (the learner's update on a CPU,
measured by ``bench.run``'s ``encoder`` rows: see docs/algorithms.md)."""
FORMS = ("bilinear", "textbook")

FUSED = {
    "encoder.tokens.weight_bias": ("encoder.tokens.weight", "encoder.tokens.bias"),
    "encoder.attention.in_weight": tuple(f"encoder.attention.{n}.weight" for n in ("query", "key", "value")),
    "encoder.attention.in_bias": tuple(f"encoder.attention.{n}.bias" for n in ("query", "key", "value")),
}
"""Parameters that ``stacked.FlatStack`` lays side by side, so each group is also one view (concatenated on dim 0)."""


class _Torch:
    """Array operations for torch tensors (differentiable; traced by torch.compile and the ONNX exporter).

    Reached only through ``TORCH``, whose first use imports torch (``__getattr__``): the workers, which
    use ``NUMPY`` alone, never import it.
    """

    @staticmethod
    def linear(x: Any, weight: Any, bias: Any) -> Any:
        """``x W^T + b`` per network: x [N, M, I] or [M, I] (shared), weight [N, O, I], bias [N, O] -> [N, M, O]."""
        if x.dim() == 2:
            x = x.expand(weight.shape[0], *x.shape)
        return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))

    @staticmethod
    def addbmm(c: Any, a: Any, b: Any) -> Any:
        """``c + a @ b``: a [N, M, K], b [N, K, O], c broadcast to [N, M, O]."""
        return torch.baddbmm(c, a, b)

    @staticmethod
    def permute(x: Any, *dims: int) -> Any:
        return x.permute(*dims)

    @staticmethod
    def softmax(x: Any, axis: int) -> Any:
        return x.softmax(dim=axis)

    @staticmethod
    def layer_norm(x: Any) -> Any:
        """Over the last axis, without the affine part (eps 1e-5, as ``nn.LayerNorm``)."""
        return F.layer_norm(x, (x.shape[-1],), eps=1e-5)

    @staticmethod
    def relu(x: Any) -> Any:
        return torch.relu(x)

    @staticmethod
    def pad_last(x: Any, width: int, value: float) -> Any:
        return F.pad(x, (0, width), value=value)

    @staticmethod
    def stack(xs: list, axis: int) -> Any:
        return torch.stack(xs, axis)

    @staticmethod
    def concat(xs: list, axis: int) -> Any:
        return torch.cat(xs, axis)

    @staticmethod
    def ones_like(x: Any) -> Any:
        return torch.ones_like(x)

    @staticmethod
    def index(x: Any) -> Any:
        return x.long()

    @staticmethod
    def to_float(x: Any) -> Any:
        return x.to(torch.float32)

    @staticmethod
    def conv2d(x: Any, weight: Any, bias: Any, stride: int, pad: tuple[tuple[int, int], tuple[int, int]]) -> Any:
        """A convolution per network, channels last: x [N, B, H, W, C] or [B, H, W, C] (shared), weight
        [N, O, C, k, k], bias [N, O], ``pad`` ((top, bottom), (left, right)) zeros -> [N, B, H', W', O].
        One grouped ``conv2d`` (a group per network)."""
        n, o, c, k, _ = weight.shape
        if x.dim() == 4:
            x = x.permute(0, 3, 1, 2).repeat(1, n, 1, 1)  # [B, N*C, H, W]
        else:
            x = x.permute(1, 0, 4, 2, 3).reshape(x.shape[1], n * c, x.shape[2], x.shape[3])
        x = F.pad(x, (pad[1][0], pad[1][1], pad[0][0], pad[0][1]))
        y = F.conv2d(x, weight.reshape(n * o, c, k, k), bias.reshape(n * o), stride=stride, groups=n)
        return y.view(y.shape[0], n, o, y.shape[2], y.shape[3]).permute(1, 0, 3, 4, 2)


class _Numpy:
    """The same operations for float32 numpy arrays."""

    @staticmethod
    def linear(x: Any, weight: Any, bias: Any) -> Any:
        return np.matmul(x, weight.transpose(0, 2, 1)) + bias[:, None]

    @staticmethod
    def addbmm(c: Any, a: Any, b: Any) -> Any:
        return np.matmul(a, b) + c

    @staticmethod
    def permute(x: Any, *dims: int) -> Any:
        return x.transpose(*dims)

    @staticmethod
    def softmax(x: Any, axis: int) -> Any:
        e = np.exp(x - x.max(axis=axis, keepdims=True))
        return e / e.sum(axis=axis, keepdims=True)

    @staticmethod
    def layer_norm(x: Any) -> Any:
        centred = x - x.mean(axis=-1, keepdims=True)
        return centred / np.sqrt((centred * centred).mean(axis=-1, keepdims=True) + 1e-5)

    @staticmethod
    def relu(x: Any) -> Any:
        return np.maximum(x, 0.0)

    @staticmethod
    def pad_last(x: Any, width: int, value: float) -> Any:
        return np.concatenate([x, np.full((*x.shape[:-1], width), value, x.dtype)], axis=-1)

    @staticmethod
    def stack(xs: list, axis: int) -> Any:
        return np.stack(xs, axis)

    @staticmethod
    def concat(xs: list, axis: int) -> Any:
        return np.concatenate(xs, axis)

    @staticmethod
    def ones_like(x: Any) -> Any:
        return np.ones_like(x)

    @staticmethod
    def index(x: Any) -> Any:
        return x.astype(np.int64)

    @staticmethod
    def to_float(x: Any) -> Any:
        return x.astype(np.float32, copy=False)

    @staticmethod
    def conv2d(x: Any, weight: Any, bias: Any, stride: int, pad: tuple[tuple[int, int], tuple[int, int]]) -> Any:
        """``_Torch.conv2d`` by im2col: each output cell's k x k window (a strided view), then one matmul."""
        n, o, c, k, _ = weight.shape
        x = np.pad(x, [(0, 0)] * (x.ndim - 3) + [pad[0], pad[1], (0, 0)])
        # [..., H', W', C, k, k]: a view; the reshape below copies each window once
        windows = sliding_window_view(x, (k, k), axis=(-3, -2))[..., ::stride, ::stride, :, :, :]
        h, w = windows.shape[-5], windows.shape[-4]
        cols = windows.reshape(n if x.ndim == 5 else 1, -1, c * k * k)  # [N or 1 (shared), B*H'*W', C*k*k]
        y = np.matmul(cols, weight.reshape(n, o, c * k * k).transpose(0, 2, 1)) + bias[:, None]
        return y.reshape(n, -1, h, w, o)


NUMPY = _Numpy()
TORCH: _Torch  # made by ``__getattr__`` on first use
Params = Mapping[str, Any]


def __getattr__(name: str) -> Any:
    """``TORCH``, made on first use, when torch is imported (the module's torch functions import it themselves)."""
    if name != "TORCH":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    global torch, F, TORCH
    import torch
    from torch.nn import functional as F
    TORCH = _Torch()
    return TORCH


def choose_form(p: Params, num_features: int) -> str:
    """``bilinear`` for feature tokens up to ``BILINEAR_MAX_TOKENS``, else ``textbook`` (always for grouped,
    embedded, image and parts' tokens)."""
    if ("tokens.proj" in p or "tokens.embed" in p or "tokens.pos" in p or num_features > BILINEAR_MAX_TOKENS
            or part_params(p, "tokens.")):
        return "textbook"
    return "bilinear"


def part_params(p: Params, prefix: str) -> list[tuple[int, int, dict[str, Any]]]:
    """A Dict or Tuple observation's parts under ``prefix`` (``tokens.`` or ``net.0.``), in order: (offset, width, the
    part's parameters named as a lone layer's: ``prefix`` + its own names); [] for one space.

    ``networks.PartsTokenizer`` and ``PartsLinear`` name each part ``p<index>_<offset>_<width>``
    (``networks.part_name``), so the parameters alone say which columns of the row a part reads."""
    return [(o, w, {own: p[name] for own, name in names}) for o, w, names in _layout(tuple(p), prefix)]


_LAYOUTS: dict[tuple[tuple[str, ...], str], tuple] = {}


def _layout(names: tuple[str, ...], prefix: str) -> tuple[tuple[int, int, tuple[tuple[str, str], ...]], ...]:
    """``part_params``'s parse of the names, once per set of names (a worker's every step asks again)."""
    if (names, prefix) in _LAYOUTS:
        return _LAYOUTS[names, prefix]
    pattern = re.compile(rf"^{re.escape(prefix)}parts\.p(\d+)_(\d+)_(\d+)\.(.+)$")
    found: dict[int, tuple[int, int, list[tuple[str, str]]]] = {}
    for name in names:
        m = pattern.match(name)
        if m:
            found.setdefault(int(m[1]), (int(m[2]), int(m[3]), []))[2].append((prefix + m[4], name))
    _LAYOUTS[names, prefix] = tuple((o, w, tuple(sub)) for o, w, sub in (found[i] for i in sorted(found)))
    return _LAYOUTS[names, prefix]


def _token_weight_bias(p: Params) -> tuple[Any, Any]:
    """Per-feature tokenizer weight and bias, [N, F, D] each, from the fused group or the members."""
    if "tokens.weight_bias" in p:
        tok = p["tokens.weight_bias"]
        f = tok.shape[1] // 2
        return tok[:, :f], tok[:, f:]
    return p["tokens.weight"], p["tokens.bias"]


def _in_projection(p: Params) -> tuple[Any, Any]:
    """The query, key and value projections side by side: weight [N, 3D, D], bias [N, 3D]."""
    if "attention.in_weight" in p:
        return p["attention.in_weight"], p["attention.in_bias"]
    import torch

    names = ("query", "key", "value")
    return (torch.cat([p[f"attention.{n}.weight"] for n in names], 1),
            torch.cat([p[f"attention.{n}.bias"] for n in names], 1))


# ----------------------------------------------------------------------------- textbook form

def tokens(xp: Any, x: Any, p: Params, images: tuple[Image | None, ...] = ()) -> Any:
    """``networks.FeatureTokenizer``, ``GroupTokenizer``, ``EmbeddingTokenizer`` or ``PartsTokenizer`` for N networks.

    [B, F] -> [N, B, T, D]. ``images``: a Dict or Tuple observation's part images (``features.stem_images``);
    an image part's tokens are its stem's cells (``conv_tokens``)."""
    layout = part_params(p, "tokens.")
    if layout:
        images = images or (None,) * len(layout)
        return xp.concat([tokens(xp, x[:, o:o + w], sub) if im is None else conv_tokens(xp, x[:, o:o + w], sub, im)
                          for (o, w, sub), im in zip(layout, images)], 2)
    if "tokens.embed" in p:
        return p["tokens.embed"][:, xp.index(x)] + p["tokens.pos"][:, None]
    if "tokens.proj" in p:
        proj = p["tokens.proj"]  # [N, T, S, D]
        n, t, s, _ = proj.shape
        groups = xp.pad_last(x, t * s - x.shape[1], 0.0).reshape(x.shape[0], t, s)  # [B, T, S]
        per_token = xp.permute(groups, 1, 0, 2)[None] @ proj  # [N, T, B, D]
        return xp.permute(per_token, 0, 2, 1, 3) + p["tokens.bias"][:, None]
    w, b = _token_weight_bias(p)
    return x[None, :, :, None] * w[:, None] + b[:, None]


def conv_tokens(xp: Any, x: Any, p: Params, image: Image) -> Any:
    """``networks.ConvTokenizer`` for N networks: [B, H*W*C] (uint8, in ``image.layout``) -> [N, B, gh*gw, D]."""
    b, (h, w, c) = x.shape[0], image[:3]
    x = xp.to_float(x) * image.scale
    x = x.reshape(b, h, w, c) if image.layout == "hwc" else xp.permute(x.reshape(b, c, h, w), 0, 2, 3, 1)
    k = p["tokens.conv.weight"].shape[-1]
    y = xp.relu(xp.conv2d(x, p["tokens.conv.weight"], p["tokens.conv.bias"], 1, ((k // 2, k // 2), (k // 2, k // 2))))
    s = p["tokens.patches.weight"].shape[-1]
    gh, gw = -(-h // s), -(-w // s)
    y = xp.conv2d(y, p["tokens.patches.weight"], p["tokens.patches.bias"], s, ((0, gh * s - h), (0, gw * s - w)))
    return y.reshape(y.shape[0], b, gh * gw, y.shape[-1]) + p["tokens.pos"][:, None]


def textbook_attention(xp: Any, t: Any, p: Params, num_heads: int) -> tuple[Any, Any]:
    """``tokens + SelfAttention(tokens)`` for N networks: t [N, B, T, D] -> ([N, B*T, D], probs [N, B, H, T, T])."""
    n, b, nt, d = t.shape
    h, dh = num_heads, d // num_heads
    w_in, b_in = _in_projection(p)
    flat = t.reshape(n, b * nt, d)
    qkv = xp.permute(xp.linear(flat, w_in, b_in).reshape(n, b, nt, 3, h, dh), 3, 0, 1, 4, 2, 5)  # [3, N, B, H, T, dh]
    q, k, v = qkv[0], qkv[1], qkv[2]
    probs = xp.softmax((q @ xp.permute(k, 0, 1, 2, 4, 3)) * (1.0 / math.sqrt(dh)), axis=-1)  # [N, B, H, Tq, Tk]
    mixed = xp.permute(probs @ v, 0, 1, 3, 2, 4).reshape(n, b * nt, d)
    return flat + xp.linear(mixed, p["attention.out.weight"], p["attention.out.bias"]), probs


# ----------------------------------------------------------------------------- bilinear form

_SCORE_INDEX: dict[tuple[int, int], torch.Tensor] = {}


def score_index(f: int, h: int) -> torch.Tensor:
    """Where each coefficient of the bilinear score form sits in the flattened query-key products.

    ``score(b, query i, key j, head h) = sum_{p, r} phi_p(x_b) phi_r(x_b) coef[p, r, j, i, h]`` with
    ``phi = [x_1 .. x_F, 1]``. ``coef[p, r, j, i, h]`` is ``g[a, c, j, i, h]`` for ``p = i`` (a = 0,
    the query's slope) or ``p = F`` (a = 1, its offset), and likewise ``r`` with ``j`` and ``c``
    for the key; every other coefficient is 0 (index ``4 F F H``, a zero appended to ``g``).
    """
    import torch

    if (f, h) in _SCORE_INDEX:
        return _SCORE_INDEX[f, h]
    if f > BILINEAR_MAX_TOKENS:
        raise ValueError(f"the bilinear form is for at most {BILINEAR_MAX_TOKENS} feature tokens, not {f}")
    zero = 4 * f * f * h
    with torch.inference_mode(False):  # a normal tensor, even when first asked for while acting
        index = torch.full((f + 1, f + 1, f, f, h), zero, dtype=torch.long)
        g = torch.arange(zero).view(2, 2, f, f, h)
        for i in range(f):
            for j in range(f):
                for a, p in ((0, i), (1, f)):
                    for c, r in ((0, j), (1, f)):
                        index[p, r, j, i] = g[a, c, j, i]
    _SCORE_INDEX[f, h] = index.view(-1)
    return _SCORE_INDEX[f, h]


def bilinear_consts(p: Params, num_heads: int) -> dict[str, torch.Tensor]:
    """What the bilinear form computes from the parameters alone (torch; independent of the batch).

    Token ``i`` is ``x_i w_i + b_i``, so its query is ``x_i * slope_i + offset_i`` (likewise its
    key and value) and every score is bilinear in ``phi = [x, 1]``: the coefficients ``coef``
    [N, (F+1)^2, F*F*H] give all scores as one matmul with the outer product ``phi phi^T``. The
    values fold into the output projection the same way (``u`` [N, 2*F*H, D]).
    """
    import torch

    w, b = _token_weight_bias(p)
    tok = torch.cat([w, b], 1)  # [N, 2F, D]: w_i rows, then b_i rows
    w_in, b_in = _in_projection(p)
    n, f2, d = tok.shape
    f, h = f2 // 2, num_heads
    dh = d // h
    # Rows (a, i): a = 0 the slope w_i W^T, a = 1 the offset b_i W^T + b; columns (q|k|v, H, dh).
    offset_rows = torch.arange(f2, device=tok.device).ge(f).to(tok.dtype).view(1, f2, 1)
    proj = torch.baddbmm(b_in.unsqueeze(1) * offset_rows, tok, w_in.mT)
    q, k, v = proj.view(n, 2, f, 3, h, dh).unbind(3)  # each [N, 2, F, H, dh]
    g = torch.einsum("naihd,ncjhd->nacjih", q, k).reshape(n, -1) * (1.0 / math.sqrt(dh))  # [N, 2*2*F*F*H]
    coef = torch.cat([g, g.new_zeros(n, 1)], 1)[:, score_index(f, h).to(tok.device)].view(n, (f + 1) ** 2, -1)
    u = torch.einsum("najhd,nehd->najhe", v, p["attention.out.weight"].view(n, d, h, dh)).reshape(n, -1, d)
    return {"coef": coef, "u": u, "w_tok": w.unsqueeze(1),
            "b_tok": (b + p["attention.out.bias"].unsqueeze(1)).unsqueeze(1)}


def bilinear_attention(xp: Any, x: Any, c: Params) -> tuple[Any, Any]:
    """``tokens + SelfAttention(tokens)`` from ``bilinear_consts``: x [B, F] -> ([N, B*F, D], probs [N, B, H, F, F])."""
    coef = c["coef"]
    n, (b, f), d = coef.shape[0], x.shape, c["u"].shape[-1]
    phi = xp.pad_last(x, 1, 1.0)  # [B, F + 1]
    outer = (phi[:, :, None] * phi[:, None, :]).reshape(b, (f + 1) ** 2)  # [B, (F+1)^2]
    probs = xp.softmax((outer @ coef).reshape(n, b, f, f, -1), axis=2)  # [N, B, F_key, F_query, H]
    # attention_i = sum_{a, j, h} probs[j, i, h] phi_a(x_j) u[a, j, h] + b_out, phi_a(x_j) = (x_j, 1).
    mixed = probs[:, :, None] * xp.stack([x, xp.ones_like(x)], 1)[None, :, :, :, None, None]
    mixed = xp.permute(mixed, 0, 1, 4, 2, 3, 5).reshape(n, b * f, -1)  # [N, B*F_query, (a, F_key, H)]
    toks = (c["b_tok"] + x[None, :, :, None] * c["w_tok"]).reshape(n, b * f, d)  # + the output bias
    return xp.addbmm(toks, mixed, c["u"]), xp.permute(probs, 0, 1, 4, 3, 2)


# ----------------------------------------------------------------------------- the encoders and the head

def attention_encoder(xp: Any, x: Any, p: Params, num_heads: int, form: str | None = None,
                      want_probs: bool = False, image: Image | tuple[Image | None, ...] | None = None
                      ) -> tuple[Any, Any]:
    """``networks.AttentionEncoder`` for N networks: [B, F] -> ([N, B, hidden], probs [N, B, H, T, T] or None).

    ``form``: ``bilinear`` or ``textbook`` (default ``choose_form``). The bilinear form takes its
    constants from ``p`` when ``prepare`` put them there, else computes them (torch only). ``image``:
    ``features.stem_images``: the observation's ``Features.image`` (its tokens are the stem's cells; the textbook
    form), or a Dict's or Tuple's part images (``tokens``).
    """
    form = form or ("bilinear" if "coef" in p else choose_form(p, x.shape[1]))
    if isinstance(image, Image):  # (an Image is a tuple too: this test first)
        t = conv_tokens(xp, x, p, image)
        nt = t.shape[2]
        res, probs = textbook_attention(xp, t, p, num_heads)
    elif form == "bilinear":
        c = p if "coef" in p else bilinear_consts(p, num_heads)
        res, probs = bilinear_attention(xp, x, c)
        nt = x.shape[1]
    elif form == "textbook":  # (a Dict's part images, if any: always this form, ``choose_form``)
        t = tokens(xp, x, p, image or ())
        nt = t.shape[2]
        res, probs = textbook_attention(xp, t, p, num_heads)
    else:
        raise ValueError(f"unknown attention form {form!r}; expected one of {', '.join(FORMS)}")
    n, b, d = res.shape[0], x.shape[0], res.shape[-1]
    pooled = xp.layer_norm(res.reshape(n, b, nt, d)).mean(2) * p["norm.weight"][:, None] + p["norm.bias"][:, None]
    return xp.relu(xp.linear(pooled, p["head.0.weight"], p["head.0.bias"])), probs if want_probs else None


def first_layer(xp: Any, x: Any, p: Params) -> Any:
    """``networks.first_layer`` (before its ReLU) for N networks: [B, F] -> [N, B, hidden]."""
    layout = part_params(p, "net.0.")
    if layout:  # networks.PartsLinear
        outs = [first_layer(xp, x[:, o:o + w], sub) for o, w, sub in layout]
        return xp.stack(outs, 0).sum(0)
    if "net.0.embed" in p:  # networks.CategoricalLinear
        return p["net.0.embed"][:, xp.index(x)].sum(2) + p["net.0.bias"][:, None]
    return xp.linear(x, p["net.0.weight"], p["net.0.bias"])


def mlp_encoder(xp: Any, x: Any, p: Params, image: Image | tuple[Image | None, ...] | None = None) -> Any:
    """``networks.MLPEncoder`` for N networks: [B, F] -> [N, B, hidden] (an image's values scaled first; a Dict's
    image part is real features to it, unscaled, whether its row is uint8 or float32)."""
    x = xp.to_float(x)
    if isinstance(image, Image):
        x = x * image.scale
    hidden = xp.relu(first_layer(xp, x, p))
    return xp.relu(xp.linear(hidden, p["net.2.weight"], p["net.2.bias"]))


def encoder_params(p: Params) -> dict[str, Any]:
    """The ``encoder.`` parameters of a head's ``p``, without that prefix."""
    return {name[len("encoder."):]: t for name, t in p.items() if name.startswith("encoder.")}


def forward(xp: Any, x: Any, p: Params, encoder: str, num_heads: int, form: str | None = None,
            image: Image | tuple[Image | None, ...] | None = None) -> Any:
    """``networks.DiscreteHead`` (an actor's logits or a critic's Q) for N networks: [B, F] -> [N, B, A]."""
    enc = encoder_params(p)
    if encoder == "attention":
        features, _ = attention_encoder(xp, x, enc, num_heads, form, image=image)
    else:
        features = mlp_encoder(xp, x, enc, image)
    return xp.linear(features, p["out.weight"], p["out.bias"])


def prepare(p: Params, encoder: str, num_heads: int, num_features: int, form: str | None = None) -> dict[str, Any]:
    """``p`` (torch) with the bilinear form's parameter-only part computed once, for many forwards under
    fixed weights (acting). A form other than the one ``choose_form`` picks is fixed with ``form``."""
    out = dict(p)
    enc = encoder_params(p)
    if encoder == "attention" and (form or choose_form(enc, num_features)) == "bilinear":
        out.update({f"encoder.{k}": v for k, v in bilinear_consts(enc, num_heads).items()})
    return out
