"""A2CPER's maths as plain functions (DESIGN.md section 1). Pure torch, no state; the numpy part
(priorities, importance weights, schedules, discounts) is ``numpy_maths``.

Shapes: B = batch, A = number of actions.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch.nn import functional as F


def expected_sarsa_target(
    rewards: torch.Tensor,
    discounts: torch.Tensor,
    terminated: torch.Tensor,
    next_probs: torch.Tensor,
    next_q: torch.Tensor,
) -> torch.Tensor:
    """``y = R + gamma_n * (1 - terminated) * sum_a' pi_targ(a'|s') Q_targ(s', a')``.

    Args:
        rewards: [B] discounted n-step reward sums.
        discounts: [B] ``gamma ** n`` for the steps actually taken.
        terminated: [B] 1.0 where the episode terminated (not truncated) inside the n steps.
        next_probs: [B, A] target-actor probabilities at ``s'``.
        next_q: [B, A] target-critic values at ``s'``.

    Returns:
        [B] targets (no gradient flows through them).
    """
    next_v = (next_probs * next_q).sum(dim=-1)
    return (rewards + discounts * (1.0 - terminated) * next_v).detach()


def critic_loss(delta: torch.Tensor, weights: torch.Tensor, kind: str = "huber") -> torch.Tensor:
    """Importance-weighted critic loss ``mean(w * l(delta))`` with l = Huber(1) or 0.5 * delta^2."""
    if kind == "huber":
        per_item = F.huber_loss(delta, torch.zeros_like(delta), reduction="none", delta=1.0)
    elif kind == "mse":
        per_item = 0.5 * delta.pow(2)
    else:
        raise ValueError(f"unknown critic loss {kind!r}")
    return (weights * per_item).mean()


def entropy(logits: torch.Tensor) -> torch.Tensor:
    """[B, A] logits -> [B] entropy of the softmax policy."""
    logp = logits.log_softmax(dim=-1)
    return -(logp.exp() * logp).sum(dim=-1)


def actor_loss_all_actions(
    logits: torch.Tensor, q: torch.Tensor, weights: torch.Tensor, entropy_coef: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``-mean(w * sum_a pi(a|s) * sg(Q(s,a) - V(s))) - c_ent * mean(H)``.

    Valid on replayed data without an importance ratio: it sums over every
    action instead of the one the behaviour policy took.

    Returns:
        (loss, mean entropy)
    """
    probs = logits.softmax(dim=-1)
    q = q.detach()
    v = (probs.detach() * q).sum(dim=-1, keepdim=True)
    advantage = q - v  # [B, A]
    ent = entropy(logits)
    loss = -(weights * (probs * advantage).sum(dim=-1)).mean() - entropy_coef * ent.mean()
    return loss, ent.mean()


def actor_loss_sampled(
    logits: torch.Tensor,
    actions: torch.Tensor,
    q: torch.Tensor,
    behaviour_probs: torch.Tensor,
    weights: torch.Tensor,
    entropy_coef: float,
    ratio_clip: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's sampled-action policy gradient (eq. 6-7) with a truncated ratio.

    ``-mean(w * min(c, pi(a|s)/mu(a|s)) * log pi(a|s) * sg(Q(s,a) - V(s))) - c_ent * mean(H)``
    """
    logp = logits.log_softmax(dim=-1)
    probs = logp.exp()
    q = q.detach()
    v = (probs.detach() * q).sum(dim=-1)
    logp_a = logp.gather(1, actions.unsqueeze(1)).squeeze(1)
    q_a = q.gather(1, actions.unsqueeze(1)).squeeze(1)
    ratio = (logp_a.detach().exp() / behaviour_probs.clamp_min(1e-8)).clamp(max=ratio_clip)
    ent = -(probs * logp).sum(dim=-1)
    loss = -(weights * ratio * logp_a * (q_a - v)).mean() - entropy_coef * ent.mean()
    return loss, ent.mean()


@torch.no_grad()
def polyak_update(params: Iterable[torch.Tensor], target_params: Iterable[torch.Tensor], tau: float) -> None:
    """``theta_targ <- tau * theta + (1 - tau) * theta_targ`` in place (paper eq. 5)."""
    params, target_params = list(params), list(target_params)
    if tau == 1.0:
        torch._foreach_copy_(target_params, params)
    else:
        torch._foreach_lerp_(target_params, params, tau)
