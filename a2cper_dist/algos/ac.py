"""On-policy advantage actor-critic with n-step returns (A2C; Mnih et al. 2016, synchronous form).

Fresh transitions are used once, in the order they arrive; the critic is a state value V(s).
"""

from __future__ import annotations

import torch

from a2cper_dist.algos.base import Algorithm, Step
from a2cper_dist.algos.defaults import DEFAULTS
from a2cper_dist.config import Config
from a2cper_dist.nn import losses
from a2cper_dist.nn.policy import build_actor, build_value
from a2cper_dist.runtime.types import TensorBatch


def bootstrapped_returns(rewards: torch.Tensor, discounts: torch.Tensor, terminated: torch.Tensor,
                         next_values: torch.Tensor) -> torch.Tensor:
    """``G = R + gamma_h * (1 - terminated) * V(s_{t+h})``, all [B]; no gradient flows through V."""
    return (rewards + discounts * (1.0 - terminated) * next_values).detach()


def policy_gradient_loss(logits: torch.Tensor, actions: torch.Tensor, returns: torch.Tensor, values: torch.Tensor,
                         entropy_coef: float, value_coef: float, behaviour_probs: torch.Tensor | None = None,
                         ratio_clip: float = 1.0) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``-mean(rho * log pi(a|s) * sg(G - V(s))) + value_coef * mean(0.5 * (G - V(s))^2) - entropy_coef * mean(H)``.

    ``rho`` is 1, or with ``behaviour_probs`` (mu of the weights that acted) the truncated importance
    ratio ``sg(min(ratio_clip, pi(a|s) / mu(a|s)))``: a correction for data acted by older weights.

    Args:
        logits: [B, A]; actions: [B]; returns: [B] (``G``, already without gradient); values: [B] V(s);
        behaviour_probs: [B, A] or None.

    Returns:
        (total loss, {"actor_loss", "critic_loss", "entropy"}, plus "ratio_mean" with the correction)
    """
    logp = logits.log_softmax(dim=-1)
    logp_a = logp.gather(1, actions.unsqueeze(1)).squeeze(1)
    advantage = returns - values
    extra: dict[str, torch.Tensor] = {}
    if behaviour_probs is None:
        actor_loss = -(logp_a * advantage.detach()).mean()
    else:
        mu_a = behaviour_probs.gather(1, actions.unsqueeze(1)).squeeze(1).clamp_min(1e-8)
        rho = (logp_a.detach().exp() / mu_a).clamp(max=ratio_clip)
        actor_loss = -(rho * logp_a * advantage.detach()).mean()
        extra["ratio_mean"] = rho.mean()
    critic_loss = 0.5 * advantage.pow(2).mean()
    ent = losses.entropy(logits).mean()
    total = actor_loss + value_coef * critic_loss - entropy_coef * ent
    return total, {"actor_loss": actor_loss, "critic_loss": critic_loss, "entropy": ent, **extra}


class AC(Algorithm):
    name = "ac"
    on_policy = True
    defaults = DEFAULTS["ac"]

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int, device: torch.device) -> None:
        super().__init__(cfg, obs_dim, num_actions, device)
        self.add_networks(actor=build_actor(cfg.network, obs_dim, num_actions), value=build_value(cfg.network, obs_dim))
        self.actor, self.value = self.networks["actor"], self.networks["value"]
        self.make_optimizer([(self.actor, cfg.learner.actor_lr), (self.value, cfg.learner.critic_lr)])

    def loss(self, b: TensorBatch, w: torch.Tensor, targets: torch.Tensor | None) -> Step:
        values = self.value(torch.cat([b.obs, b.next_obs]))  # one pass for V(s) and V(s')
        v, v_next = values[: len(b.obs)], values[len(b.obs):]
        g = bootstrapped_returns(b.reward, b.discount, b.terminated, v_next.detach())
        ratio = self.cfg.baselines.staleness == "ratio"
        total, stats = policy_gradient_loss(self.actor(b.obs), b.action, g, v, self.cfg.learner.entropy_coef,
                                            self.cfg.baselines.value_coef, b.behaviour_probs if ratio else None,
                                            self.cfg.learner.ratio_clip)
        return Step(total, (g - v).detach(), {**stats, "v_mean": v.mean()})
