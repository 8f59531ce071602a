"""N networks of one architecture run as one: stacked weights, one kernel per layer for all of them.

The learner's actor and Q-critic (and their two targets) have the same shape, so each pair
lives in one ``[N, P]`` tensor (``FlatStack``) and one functional forward (``forward``)
computes both with batched matmuls: every layer is one kernel over both networks instead of
one per network. Clipping and Adam then work on the rows of that one tensor
(``clip_rows_``, ``StackedAdam``). The modules keep their parameters, as views of the
stack's rows, so their ``state_dict`` (checkpoints, weight publication) is unchanged.

The attention uses that the tokenizer is affine in each feature: token ``t_i = x_i w_i + b_i``,
so its query is ``x_i (w_i W_q^T) + (b_i W_q^T + b_q)`` and likewise its key and value. A score
is then a bilinear form in ``phi = [x_1 .. x_F, 1]``, and one matmul of the outer product
``phi phi^T`` [B, (F+1)^2] with parameter-only coefficients [(F+1)^2, F*F*H]
(``attention_consts``) gives every score of a batch, instead of a broadcast product over
``d_model`` and its reduction. The values and the output projection fold the same way into one
batched matmul. The function is ``networks.SelfAttention``'s textbook form;
``tests/unit/test_stacked.py`` checks outputs, losses, gradients and updated parameters
against it. ``prepare`` computes the parameter-only part once for acting under fixed weights.

Shapes: N = stacked networks, B = batch, F = features (tokens), D = d_model, H = heads, A = actions.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence

import torch
from torch import nn
from torch.nn import functional as F

Params = Mapping[str, torch.Tensor]
"""State-dict names of one network -> tensors with a leading N dimension."""


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``x W^T + b`` per network: x [N, B, I] or [B, I] (shared), weight [N, O, I], bias [N, O] -> [N, B, O]."""
    if x.dim() == 2:
        x = x.expand(weight.shape[0], *x.shape)
    return torch.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))


FUSED = {
    "encoder.tokens.weight_bias": ("encoder.tokens.weight", "encoder.tokens.bias"),
    "encoder.attention.in_weight": tuple(f"encoder.attention.{n}.weight" for n in ("query", "key", "value")),
    "encoder.attention.in_bias": tuple(f"encoder.attention.{n}.bias" for n in ("query", "key", "value")),
}
"""Parameters that ``FlatStack`` lays side by side, so each group is also one view (concatenated on dim 0)."""


_SCORE_INDEX: dict[tuple[int, int], torch.Tensor] = {}


def score_index(f: int, h: int) -> torch.Tensor:
    """Where each coefficient of the bilinear score form sits in the flattened query-key products.

    ``score(b, query i, key j, head h) = sum_{p, r} phi_p(x_b) phi_r(x_b) coef[p, r, j, i, h]`` with
    ``phi = [x_1 .. x_F, 1]``. ``coef[p, r, j, i, h]`` is ``g[a, c, j, i, h]`` for ``p = i`` (a = 0,
    the query's slope) or ``p = F`` (a = 1, its offset), and likewise ``r`` with ``j`` and ``c``
    for the key; every other coefficient is 0 (index ``4 F F H``, a zero appended to ``g``).
    """
    if (f, h) in _SCORE_INDEX:
        return _SCORE_INDEX[f, h]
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


def attention_encoder(x: torch.Tensor, p: Params, num_heads: int) -> torch.Tensor:
    """``networks.AttentionEncoder`` for N networks: [B, F] -> [N, B, hidden]."""
    probs, attended_plus_tokens = _attention(x, p if "coef" in p else {**p, **attention_consts(p, num_heads)}, True)
    n, b = probs.shape[:2]
    d = p["norm.weight"].shape[-1]
    normed = F.layer_norm(attended_plus_tokens.view(n, b, -1, d), (d,), eps=1e-5)
    pooled = torch.addcmul(p["norm.bias"].unsqueeze(1), normed.mean(dim=2), p["norm.weight"].unsqueeze(1))
    return torch.relu(linear(pooled, p["head.0.weight"], p["head.0.bias"]))


def attention_probs(x: torch.Tensor, p: Params, num_heads: int) -> torch.Tensor:
    """The attention weights [N, B, H, F_query, F_key] of ``networks.AttentionEncoder``, for inspection."""
    probs, _ = _attention(x, attention_consts(p, num_heads), want_output=False)
    return probs.permute(0, 1, 4, 3, 2)


def attention_consts(p: Params, num_heads: int) -> dict[str, torch.Tensor]:
    """What the attention computes from its parameters alone (independent of the batch).

    Token ``i`` is ``x_i w_i + b_i``, so its query is ``x_i * slope_i + offset_i`` (likewise its
    key and value) and every score is bilinear in ``phi = [x, 1]``: the coefficients ``coef``
    [N, (F+1)^2, F*F*H] give all scores as one matmul with the outer product ``phi phi^T``. The
    values fold into the output projection the same way (``u`` [N, 2*F*H, D]).
    """
    tok = p["tokens.weight_bias"]  # [N, 2F, D]: w_i rows, then b_i rows
    n, f2, d = tok.shape
    f, h = f2 // 2, num_heads
    dh = d // h
    # Rows (a, i): a = 0 the slope w_i W^T, a = 1 the offset b_i W^T + b; columns (q|k|v, H, dh).
    offset_rows = torch.arange(f2, device=tok.device).ge(f).to(tok.dtype).view(1, f2, 1)
    proj = torch.baddbmm(p["attention.in_bias"].unsqueeze(1) * offset_rows, tok, p["attention.in_weight"].mT)
    q, k, v = proj.view(n, 2, f, 3, h, dh).unbind(3)  # each [N, 2, F, H, dh]
    g = torch.einsum("naihd,ncjhd->nacjih", q, k).reshape(n, -1) * (1.0 / math.sqrt(dh))  # [N, 2*2*F*F*H]
    coef = torch.cat([g, g.new_zeros(n, 1)], 1)[:, score_index(f, h).to(tok.device)].view(n, (f + 1) ** 2, -1)
    u = torch.einsum("najhd,nehd->najhe", v, p["attention.out.weight"].view(n, d, h, dh)).reshape(n, -1, d)
    return {"coef": coef, "u": u, "w_tok": tok[:, :f].unsqueeze(1),
            "b_tok": (tok[:, f:] + p["attention.out.bias"].unsqueeze(1)).unsqueeze(1)}


def _attention(x: torch.Tensor, c: Params, want_output: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Self-attention over feature tokens with its residual, from ``attention_consts``: probs
    [N, B, F_key, F_query, H] and ``tokens + attention(tokens)`` [N, B * F, D]."""
    coef = c["coef"]
    n, (b, f), d = coef.shape[0], x.shape, c["u"].shape[-1]
    phi = F.pad(x, (0, 1), value=1.0)  # [B, F + 1]
    outer = (phi.unsqueeze(2) * phi.unsqueeze(1)).view(b, (f + 1) ** 2)  # [B, (F+1)^2]
    probs = torch.matmul(outer, coef).view(n, b, f, f, -1).softmax(dim=2)  # [N, B, F_key, F_query, H]
    if not want_output:
        return probs, None
    # attention_i = sum_{a, j, h} probs[j, i, h] phi_a(x_j) u[a, j, h] + b_out, phi_a(x_j) = (x_j, 1).
    mixed = probs.unsqueeze(2) * torch.stack([x, torch.ones_like(x)], 1)[None, :, :, :, None, None]
    mixed = mixed.permute(0, 1, 4, 2, 3, 5).reshape(n, b * f, -1)  # [N, B*F_query, (a, F_key, H)]
    tokens = torch.addcmul(c["b_tok"], x[None, :, :, None], c["w_tok"]).view(n, b * f, d)  # + the output bias
    return probs, torch.baddbmm(tokens, mixed, c["u"])


def prepare(p: Params, encoder: str, num_heads: int) -> dict[str, torch.Tensor]:
    """``p`` with the attention's parameter-only part computed once, for many forwards under fixed weights
    (acting). Encoder names lose their ``encoder.`` prefix."""
    enc = {name[len("encoder."):]: t for name, t in p.items() if name.startswith("encoder.")}
    if encoder == "attention":
        enc.update(attention_consts(enc, num_heads))
    return {**{f"encoder.{k}": t for k, t in enc.items()}, "out.weight": p["out.weight"], "out.bias": p["out.bias"]}


def mlp_encoder(x: torch.Tensor, p: Params) -> torch.Tensor:
    """``networks.MLPEncoder`` for N networks: [B, F] -> [N, B, hidden]."""
    hidden = torch.relu(linear(x, p["net.0.weight"], p["net.0.bias"]))
    return torch.relu(linear(hidden, p["net.2.weight"], p["net.2.bias"]))


def forward(x: torch.Tensor, p: Params, encoder: str, num_heads: int) -> torch.Tensor:
    """``networks.DiscreteHead`` (an actor's logits or a critic's Q) for N networks: [B, F] -> [N, B, A]."""
    enc = {name[len("encoder."):]: t for name, t in p.items() if name.startswith("encoder.")}
    features = attention_encoder(x, enc, num_heads) if encoder == "attention" else mlp_encoder(x, enc)
    return linear(features, p["out.weight"], p["out.bias"])


class FlatStack:
    """The parameters of N modules of one architecture as the rows of one ``[N, P]`` tensor.

    After construction each module's parameters are views of its row (no gradient of their
    own): ``state_dict`` and ``load_state_dict`` read and write the stack, so checkpoints and
    published weights keep the modules' format. Training goes through ``params()``, which also
    gives each ``FUSED`` group present as one view instead of its members.
    """

    def __init__(self, modules: Sequence[nn.Module], device: torch.device, requires_grad: bool) -> None:
        shapes = {name: tuple(t.shape) for name, t in modules[0].named_parameters()}
        for m in modules[1:]:
            if {k: tuple(t.shape) for k, t in m.named_parameters()} != shapes:
                raise ValueError("stacked modules must have the same parameter names and shapes")
        self.groups = {g: names for g, names in FUSED.items() if all(n in shapes for n in names)}
        grouped = [n for names in self.groups.values() for n in names]
        self.names = grouped + [n for n in shapes if n not in grouped]  # each group's members side by side
        self.shapes = [shapes[n] for n in self.names]
        self.sizes = [math.prod(s) for s in self.shapes]
        rows = []
        for m in modules:
            own = dict(m.named_parameters())
            rows.append(torch.cat([own[n].detach().reshape(-1) for n in self.names]))
        self.flat = torch.stack(rows).to(device).requires_grad_(requires_grad)  # [N, P]
        self.modules = list(modules)
        self._bind()
        # params() splits the row into the groups (each one piece) and the other parameters.
        member = {n: g for g, names in self.groups.items() for n in names}
        self.pieces: list[tuple[str, int, tuple[int, ...]]] = []
        for name, shape in zip(self.names, self.shapes):
            group = member.get(name)
            if group is None:
                self.pieces.append((name, math.prod(shape), shape))
            elif name == self.groups[group][0]:
                members = [shapes[m] for m in self.groups[group]]
                self.pieces.append((group, sum(math.prod(m) for m in members),
                                    (sum(m[0] for m in members), *shape[1:])))

    def _bind(self) -> None:
        """Makes every module parameter a view of its row of ``flat``."""
        storage = self.flat.detach()
        for row, module in enumerate(self.modules):
            for name, shape, piece in zip(self.names, self.shapes, storage[row].split(self.sizes)):
                owner, _, leaf = name.rpartition(".")
                sub = module.get_submodule(owner) if owner else module
                sub._parameters[leaf] = nn.Parameter(piece.view(shape), requires_grad=False)

    def __deepcopy__(self, memo: dict) -> FlatStack:
        """A copy whose modules (the same copies as elsewhere in the copied object) view the copied stack."""
        new = FlatStack.__new__(FlatStack)
        memo[id(self)] = new
        new.__dict__.update({k: copy.deepcopy(v, memo) for k, v in self.__dict__.items()})
        new._bind()
        return new

    def params(self, flat: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """Name -> [N, *shape] views of ``flat`` (default: the stack's; gradients flow into it); a fused group is one view."""
        flat = self.flat if flat is None else flat
        n = flat.shape[0]
        chunks = flat.split([size for _, size, _ in self.pieces], dim=1)
        return {name: chunk.view(n, *shape) for (name, _, shape), chunk in zip(self.pieces, chunks)}


def clip_rows_(grad: torch.Tensor, max_norm: float) -> torch.Tensor:
    """Clips each row of ``grad`` [N, P] to global norm ``max_norm`` in place (0: no clipping); returns the norms [N].

    The arithmetic of ``torch.nn.utils.clip_grad_norm_`` applied to each network's parameters.
    """
    norms = torch.linalg.vector_norm(grad, dim=1)
    if max_norm > 0:
        grad.mul_((max_norm / (norms + 1e-6)).clamp_(max=1.0).unsqueeze(1))
    return norms


class StackedAdam:
    """Adam on the rows of one ``[N, P]`` parameter, each row with its own learning rate.

    The arithmetic of ``torch.optim.Adam`` (no weight decay, no amsgrad), in a handful of
    kernels over the whole stack.
    """

    def __init__(self, param: torch.Tensor, lrs: Sequence[float], betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        if len(lrs) != param.shape[0]:
            raise ValueError(f"{len(lrs)} learning rates for {param.shape[0]} rows")
        self.param = param
        self.lrs = [float(lr) for lr in lrs]
        self.lr = torch.tensor(self.lrs, dtype=param.dtype, device=param.device).unsqueeze(1)  # [N, 1]
        self.betas, self.eps = betas, eps
        self.steps = 0
        self.exp_avg = torch.zeros_like(param, requires_grad=False)
        self.exp_avg_sq = torch.zeros_like(param, requires_grad=False)

    def zero_grad(self, set_to_none: bool = True) -> None:
        self.param.grad = None

    @torch.no_grad()
    def step(self) -> None:
        grad = self.param.grad
        b1, b2 = self.betas
        self.steps += 1
        self.exp_avg.lerp_(grad, 1.0 - b1)
        self.exp_avg_sq.mul_(b2).addcmul_(grad, grad, value=1.0 - b2)
        denom = (self.exp_avg_sq.sqrt() / math.sqrt(1.0 - b2 ** self.steps)).add_(self.eps)
        self.param.addcdiv_(self.exp_avg * (self.lr / (1.0 - b1 ** self.steps)), denom, value=-1.0)

    def state_dict(self) -> dict:
        return {"kind": "stacked-adam", "steps": self.steps, "lrs": list(self.lrs), "betas": list(self.betas),
                "eps": self.eps, "exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone()}

    def load_state_dict(self, state: Mapping) -> None:
        """Restores the moments and step count (learning rates stay this config's)."""
        if not isinstance(state, Mapping) or state.get("kind") != "stacked-adam":
            raise ValueError("not a stacked-adam optimizer state")
        for name in ("exp_avg", "exp_avg_sq"):
            t = state[name]
            if not isinstance(t, torch.Tensor) or t.shape != self.param.shape:
                raise ValueError(f"optimizer {name} has shape {getattr(t, 'shape', None)}, "
                                 f"expected {tuple(self.param.shape)}")
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.steps = int(state["steps"])
