"""A2CPER (DESIGN.md section 1): attention actor and Q-critic, Polyak targets, PER. Maths in ``losses``."""

from __future__ import annotations

import copy

import torch

from a2cper_dist import losses
from a2cper_dist.algos.base import Algorithm, Step
from a2cper_dist.config import Config
from a2cper_dist.policy import build_actor, build_critic
from a2cper_dist.types import TransitionBatch


class A2CPER(Algorithm):
    name = "a2cper"

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int, device: torch.device) -> None:
        super().__init__(cfg, obs_dim, num_actions, device)
        actor = build_actor(cfg.network, obs_dim, num_actions)
        critic = build_critic(cfg.network, obs_dim, num_actions)
        self.add_networks(actor=actor, critic=critic,
                          target_actor=copy.deepcopy(actor).requires_grad_(False),
                          target_critic=copy.deepcopy(critic).requires_grad_(False))
        self.actor, self.critic = self.networks["actor"], self.networks["critic"]
        self.target_actor, self.target_critic = self.networks["target_actor"], self.networks["target_critic"]
        self.make_optimizer([(self.actor, cfg.learner.actor_lr), (self.critic, cfg.learner.critic_lr)])

    @torch.no_grad()
    def precompute(self, data: TransitionBatch, first: int) -> torch.Tensor:
        """Expected-SARSA targets from the target networks, for batches ``first..K-1`` in one pass."""
        next_obs = data.next_obs[first:]
        flat = next_obs.reshape(-1, next_obs.shape[-1])
        y = losses.expected_sarsa_target(data.reward[first:].reshape(-1), data.discount[first:].reshape(-1),
                                         data.terminated[first:].reshape(-1),
                                         self.target_actor(flat).softmax(dim=-1), self.target_critic(flat))
        return y.view(next_obs.shape[0], next_obs.shape[1])

    def loss(self, b: TransitionBatch, w: torch.Tensor, y: torch.Tensor | None) -> Step:
        lc = self.cfg.learner
        assert y is not None
        q = self.critic(b.obs)  # [B, A]
        q_a = q.gather(1, b.action.unsqueeze(1)).squeeze(1)
        delta = y - q_a
        critic_loss = losses.critic_loss(delta, w, lc.critic_loss)
        logits = self.actor(b.obs)
        if lc.actor_loss == "all_actions":
            actor_loss, ent = losses.actor_loss_all_actions(logits, q, w, lc.entropy_coef)
        else:
            mu_a = b.behaviour_probs.gather(1, b.action.unsqueeze(1)).squeeze(1)
            actor_loss, ent = losses.actor_loss_sampled(logits, b.action, q, mu_a, w, lc.entropy_coef, lc.ratio_clip)
        stats = {"critic_loss": critic_loss, "actor_loss": actor_loss, "entropy": ent, "q_mean": q_a.mean()}
        return Step(critic_loss + actor_loss, delta, stats)

    def after_step(self) -> bool:
        return self.soft_update([(self.actor, self.target_actor), (self.critic, self.target_critic)])
