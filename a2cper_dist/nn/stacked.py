"""N networks of one architecture run as one: stacked weights, one kernel per layer for all of them.

The learner's actor and Q-critic (and their two targets) have the same shape, so each pair
lives in one ``[N, P]`` tensor (``FlatStack``) and one functional forward (``forward``, the
torch side of ``forms``) computes both with batched matmuls: every layer is one kernel over both
networks instead of one per network. Clipping and Adam then work on the rows of that one tensor
(``clip_rows_``, ``StackedAdam``). The modules keep their parameters, as views of the stack's
rows, so their ``state_dict`` (checkpoints, weight publication) is unchanged.

The attention's forms (bilinear at a few features, textbook above) are ``forms``'s, derived
from ``networks``; ``tests/unit/test_attention_forms.py`` checks them against the modules and
``tests/unit/test_stacked.py`` checks the whole update (losses, gradients, Adam, targets).

Shapes: N = stacked networks, B = batch, F = features, D = d_model, H = heads, A = actions.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping, Sequence

import torch
from torch import nn

from a2cper_dist.config import NetworkConfig
from a2cper_dist.nn import forms
from a2cper_dist.nn.forms import FUSED
from a2cper_dist.nn.networks import Image, group_size, image_of, parts

Params = Mapping[str, torch.Tensor]
"""State-dict names of one network -> tensors with a leading N dimension."""

__all__ = ["FUSED", "FlatStack", "StackedAdam", "clip_rows_", "forward", "linear", "warm_up"]


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """``x W^T + b`` per network: x [N, B, I] or [B, I] (shared), weight [N, O, I], bias [N, O] -> [N, B, O]."""
    return forms.TORCH.linear(x, weight, bias)


def forward(x: torch.Tensor, p: Params, encoder: str, num_heads: int, form: str | None = None,
            image: Image | tuple[Image | None, ...] | None = None) -> torch.Tensor:
    """``networks.DiscreteHead`` (an actor's logits or a critic's Q) for N networks: [B, F] -> [N, B, A]
    (``image``: ``features.stem_images``: the observation's ``Features.image``, x its uint8 rows; or a Dict's part
    images)."""
    return forms.forward(forms.TORCH, x, p, encoder, num_heads, form, image)


def warm_up(obs_dim: int, net: NetworkConfig) -> None:
    """Builds the bilinear form's constant index when that form will run, so a compile finds it made."""
    if net.encoder == "attention" and not parts(obs_dim) and image_of(obs_dim) is None \
            and group_size(obs_dim, net.max_tokens) == 1 \
            and obs_dim <= forms.BILINEAR_MAX_TOKENS:
        forms.score_index(obs_dim, net.num_heads)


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
        """Name -> [N, *shape] views of ``flat`` (default: the stack's; gradients flow into it).

        A fused group is one view."""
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
        assert grad is not None  # step() follows a backward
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
