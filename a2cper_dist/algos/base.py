"""What an algorithm plug-in gives the runtime, and the update loop they share. No Ray.

The runtime (env workers, replay or on-policy queue, learner shell, checkpoints)
is the same for every algorithm. A plug-in says:

- which network the env workers act with (``build_acting``); how its outputs
  become the behaviour policy and the n of its returns are in ``acting`` (no
  torch: the workers' processes never import it);
- what data it learns from: replayed n-step transitions, or fresh ones used
  once in arrival order (``on_policy``);
- its networks, optimizer and loss (``loss``), and whether its targets can be
  computed once for several batches (``precompute``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np
import torch
from torch import nn

from a2cper_dist.config import Config, NetworkConfig
from a2cper_dist.nn import losses, numpy_maths
from a2cper_dist.nn.policy import build_actor
from a2cper_dist.runtime.types import TensorBatch


class Optimizer(Protocol):
    """What ``apply`` and the checkpoint need of an optimizer: ``torch.optim.Optimizer`` or ``StackedAdam``."""

    def zero_grad(self, set_to_none: bool = ...) -> None: ...

    def step(self) -> object: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state_dict: dict[str, Any], /) -> None: ...


class Step(NamedTuple):
    """One batch's loss, its TD errors (for priorities) and the scalars to report."""

    loss: torch.Tensor
    delta: torch.Tensor
    """[B] TD errors; the replay turns them into priorities."""
    stats: dict[str, torch.Tensor]


class UpdateResult(NamedTuple):
    delta: torch.Tensor
    """[K, B] TD errors, NaN for a batch whose update was skipped."""
    stats: dict[str, float]
    applied: int
    skipped: int


class Algorithm:
    """Base of every plug-in: owns ``networks`` and ``optimizer``; runs K updates per call."""

    name: ClassVar[str] = ""
    on_policy: ClassVar[bool] = False
    """True: learn from fresh transitions once each, in arrival order (no replay, no priorities)."""
    defaults: ClassVar[dict[str, dict[str, Any]]] = {}
    """Config this algorithm starts from: above the defaults, below env files, flags and ``--set``."""

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int, device: torch.device) -> None:
        self.cfg = cfg
        self.device = device
        self.num_actions = num_actions
        self.networks: dict[str, nn.Module] = {}
        """Every module a checkpoint holds, targets included."""
        self.param_groups: list[list[nn.Parameter]] = []
        """Parameter lists clipped separately (one per trained network)."""
        self.optimizer: Optimizer | None = None
        self.updates = 0

    # ------------------------------------------------------------------ acting (env workers, evaluation)
    @staticmethod
    def build_acting(net: NetworkConfig, obs_dim: int, num_actions: int) -> nn.Module:
        """The network env workers act with (by default an actor); ``acting`` is its trained copy."""
        return build_actor(net, obs_dim, num_actions)

    @property
    def acting(self) -> nn.Module:
        return self.networks["actor"]

    # ------------------------------------------------------------------ learning
    def add_networks(self, **modules: nn.Module) -> None:
        for name, module in modules.items():
            self.networks[name] = module.to(self.device)

    def make_optimizer(self, groups: list[tuple[nn.Module, float]]) -> None:
        """One Adam with a parameter group (and its own learning rate) per trained network."""
        self.param_groups = [list(m.parameters()) for m, _ in groups]
        self.optimizer = torch.optim.Adam([{"params": p, "lr": lr} for p, (_, lr) in zip(self.param_groups, groups)],
                                          fused=True)

    def compile(self, mode: str) -> None:
        """Starts compiling the update (``compiled.MODES``); plug-ins without pure loss functions stay eager."""

    def compile_status(self) -> str:
        return "eager"

    def precompute(self, data: TensorBatch, first: int) -> torch.Tensor | None:
        """Targets [K - first, B] for batches ``first..K-1`` in one pass, or None to compute them per batch.

        Only valid while the networks they use do not change: ``after_step`` returning True drops them.
        """
        return None

    def loss(self, batch: TensorBatch, weights: torch.Tensor, targets: torch.Tensor | None) -> Step:
        """The loss of one batch ([B] tensors) with importance weights [B]."""
        raise NotImplementedError

    def after_step(self) -> bool:
        """Called after each applied update (``updates`` already counts it); True when precomputed targets are stale."""
        return False

    def update(self, data: TensorBatch, weights: torch.Tensor) -> UpdateResult:
        """One gradient step per batch of ``data`` ([K, B, ...] tensors); ``weights`` [K, B]."""
        k_total = weights.shape[0]
        sums: dict[str, torch.Tensor]
        deltas, sums, applied = [], {}, 0
        targets, first = None, 0
        for k in range(k_total):
            if targets is None:
                targets, first = self.precompute(data, k), k
            batch = TensorBatch(*(a[k] for a in data))
            step = self.loss(batch, weights[k], None if targets is None else targets[k - first])
            if not self.apply(step.loss):  # never applied; NaN priorities are dropped by the replay
                deltas.append(torch.full_like(step.delta, float("nan")))
                continue
            applied += 1
            self.updates += 1
            deltas.append(step.delta.detach())
            for name, value in step.stats.items():
                sums[name] = sums.get(name, 0.0) + value.detach()
            if self.after_step():
                targets = None
        stats = {name: float(v) / applied for name, v in sums.items()} if applied else {}
        return UpdateResult(torch.stack(deltas), stats, applied, k_total - applied)

    def apply(self, loss: torch.Tensor) -> bool:
        """Backward, clip each network's gradient, step; False (nothing applied) when not finite."""
        assert self.optimizer is not None
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip = self.cfg.learner.max_grad_norm
        if clip > 0:
            norms = [torch.nn.utils.clip_grad_norm_(p, clip, foreach=True) for p in self.param_groups]
        else:  # no clipping, but a finite loss can still have an infinite gradient (sqrt at 0)
            norms = [torch.nn.utils.get_total_norm([q.grad for q in p if q.grad is not None], foreach=True)
                     for p in self.param_groups]
        if not bool(torch.isfinite(torch.stack([*norms, loss.detach()])).all()):
            self.optimizer.zero_grad(set_to_none=True)
            return False
        self.optimizer.step()
        return True

    def soft_update(self, online: Iterable[torch.Tensor], target: Iterable[torch.Tensor]) -> bool:
        """Polyak-updates ``target`` towards ``online`` every ``target_update_period`` updates; True when it did."""
        lc = self.cfg.learner
        if self.updates % lc.target_update_period:
            return False
        losses.polyak_update(online, target, lc.tau)
        return True


def priorities_or_none(algo: Algorithm, delta: np.ndarray) -> np.ndarray | None:
    """New priorities from TD errors; None for on-policy algorithms, which have no replay."""
    if algo.on_policy:
        return None
    rc = algo.cfg.replay
    return numpy_maths.priorities(delta, rc.eps, rc.alpha)
