"""ACER's policy gradient: truncated importance weights with bias correction (Wang et al. 2016, eq. 9-10).

What is and is not Wang et al.'s ACER here:

- The actor's gradient is theirs: the sampled action's ratio truncated at ``c``
  (``learner.ratio_clip``), plus the bias-correction term over all actions, weighted by
  ``[1 - c / rho(a)]_+``, which needs the whole behaviour distribution mu(.|s) (the workers
  store it).
- The critic learns from Retrace with one step (``worker.n_step`` 1): ``Q_ret = r + gamma *
  V(s')``, exact for length-1 sequences; longer n uses the runtime's uncorrected n-step
  return instead of Retrace over a sequence.
- Replay is uniform, as in the paper. Bootstraps use Polyak target networks (the paper uses the
  current ones); there is no trust region and no average policy network.
"""

from __future__ import annotations

import torch

from a2cper_dist.algos.a2cper import A2CPER
from a2cper_dist.algos.defaults import DEFAULTS
from a2cper_dist.nn import losses


def acer_actor_loss(logits: torch.Tensor, actions: torch.Tensor, q: torch.Tensor, q_ret: torch.Tensor,
                    behaviour_probs: torch.Tensor, weights: torch.Tensor, c: float,
                    entropy_coef: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``-mean(w * (min(c, rho_a) log pi(a|s) (Q_ret - V) + sum_b pi(b) [1 - c/rho_b]_+ log pi(b|s) (Q(s,b) - V)))``
    ``- entropy_coef * mean(H)``, with ``rho_b = pi(b|s) / mu(b|s)`` and ``V = sum_b pi(b) Q(s,b)``.

    Args:
        logits: [B, A]; actions: [B]; q: [B, A] critic values; q_ret: [B] target of the taken action;
        behaviour_probs: [B, A] mu(.|s); weights: [B] importance weights of the replay.

    Returns:
        (loss, mean entropy)
    """
    logp = logits.log_softmax(dim=-1)
    probs = logp.exp()
    pi, q = probs.detach(), q.detach()
    v = (pi * q).sum(dim=-1)
    rho = pi / behaviour_probs.clamp_min(1e-8)  # [B, A]
    a = actions.unsqueeze(1)
    rho_a, logp_a = rho.gather(1, a).squeeze(1), logp.gather(1, a).squeeze(1)
    truncated = rho_a.clamp(max=c) * logp_a * (q_ret - v)
    correction = (pi * (1.0 - c / rho.clamp_min(1e-8)).clamp_min(0.0) * logp * (q - v.unsqueeze(1))).sum(dim=-1)
    ent = losses.entropy(logits)
    loss = -(weights * (truncated + correction)).mean() - entropy_coef * ent.mean()
    return loss, ent.mean()


class ACER(A2CPER):
    """A2CPER's networks and targets (actor, Q-critic, Polyak copies) with ACER's actor loss."""

    name = "acer"
    defaults = DEFAULTS["acer"]

    def loss_fn(self, flat: torch.Tensor, obs: torch.Tensor, action: torch.Tensor, behaviour_probs: torch.Tensor,
                q_ret: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """``q_ret`` is ``precompute``'s one-step Retrace target, from the target networks."""
        lc = self.cfg.learner
        logits, q = self.actor_critic(obs, flat)
        q_a = q.gather(1, action.unsqueeze(1)).squeeze(1)
        delta = q_ret - q_a
        critic_loss = losses.critic_loss(delta, w, lc.critic_loss)
        actor_loss, ent = acer_actor_loss(logits, action, q, q_ret, behaviour_probs, w, lc.ratio_clip, lc.entropy_coef)
        stats = {"critic_loss": critic_loss, "actor_loss": actor_loss, "entropy": ent, "q_mean": q_a.mean()}
        return critic_loss + actor_loss, delta, stats
