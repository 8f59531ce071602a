"""Double DQN with a target network on n-step returns; with PER by default (Ape-X style).

van Hasselt et al. 2016 (double Q-learning target), Horgan et al. 2018 (Ape-X: n-step returns,
prioritized replay, many actors). Exploration is epsilon-greedy, annealed linearly (``acting.behaviour``:
the env workers run it without torch).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from a2cper_dist.algos.base import Algorithm, Step
from a2cper_dist.algos.defaults import DEFAULTS
from a2cper_dist.config import Config, NetworkConfig
from a2cper_dist.nn import losses
from a2cper_dist.nn.policy import build_critic
from a2cper_dist.runtime.types import TensorBatch


def double_q_target(rewards: torch.Tensor, discounts: torch.Tensor, terminated: torch.Tensor,
                    next_q_online: torch.Tensor, next_q_target: torch.Tensor) -> torch.Tensor:
    """``y = R + gamma_n * (1 - terminated) * Q_targ(s', argmax_a Q(s', a))``.

    Args:
        rewards, discounts, terminated: [B], as in ``losses.expected_sarsa_target``.
        next_q_online: [B, A] the online network at ``s'`` (picks the action).
        next_q_target: [B, A] the target network at ``s'`` (values it).
    """
    best = next_q_online.argmax(dim=-1, keepdim=True)
    next_v = next_q_target.gather(1, best).squeeze(1)
    return (rewards + discounts * (1.0 - terminated) * next_v).detach()


class DQN(Algorithm):
    name = "dqn"
    defaults = DEFAULTS["dqn"]

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int, device: torch.device) -> None:
        super().__init__(cfg, obs_dim, num_actions, device)
        q = build_critic(cfg.network, obs_dim, num_actions)
        self.add_networks(q=q, target_q=copy.deepcopy(q).requires_grad_(False))
        self.q, self.target_q = self.networks["q"], self.networks["target_q"]
        self.make_optimizer([(self.q, cfg.learner.critic_lr)])

    @staticmethod
    def build_acting(net: NetworkConfig, obs_dim: int, num_actions: int) -> nn.Module:
        return build_critic(net, obs_dim, num_actions)

    @property
    def acting(self) -> nn.Module:
        return self.q

    def loss(self, b: TensorBatch, w: torch.Tensor, targets: torch.Tensor | None) -> Step:
        with torch.no_grad():
            y = double_q_target(b.reward, b.discount, b.terminated, self.q(b.next_obs), self.target_q(b.next_obs))
        q_a = self.q(b.obs).gather(1, b.action.unsqueeze(1)).squeeze(1)
        delta = y - q_a
        loss = losses.critic_loss(delta, w, self.cfg.learner.critic_loss)
        return Step(loss, delta, {"critic_loss": loss, "q_mean": q_a.mean()})

    def after_step(self) -> bool:
        return self.soft_update(self.q.parameters(), self.target_q.parameters())
