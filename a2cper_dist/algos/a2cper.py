"""A2CPER (DESIGN.md section 1): attention actor and Q-critic, Polyak targets, PER. Maths in ``losses``.

The actor and the critic run as one stacked network (``stacked``): every layer of both is
one kernel, and clipping, Adam and the Polyak update are a few kernels over one tensor. The
same for the two targets. ``networks`` still holds the four modules (views of the stacks),
so checkpoints and published weights keep their format. The loss and the targets are pure
functions of the stacks and the batch, so ``compiled`` can swap in their compiled twins.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from a2cper_dist.algos.base import Algorithm, Step
from a2cper_dist.config import Config
from a2cper_dist.nn import losses, stacked
from a2cper_dist.nn.compiled import Compiled
from a2cper_dist.nn.features import cardinalities, obs_dtype, parts, stem_images
from a2cper_dist.nn.policy import build_actor, build_critic
from a2cper_dist.runtime.types import TensorBatch


class A2CPER(Algorithm):
    name = "a2cper"

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int, device: torch.device) -> None:
        super().__init__(cfg, obs_dim, num_actions, device)
        actor = build_actor(cfg.network, obs_dim, num_actions)
        critic = build_critic(cfg.network, obs_dim, num_actions)
        target_actor, target_critic = copy.deepcopy(actor), copy.deepcopy(critic)
        self.online = stacked.FlatStack([actor, critic], device, requires_grad=True)  # rows: actor, critic
        self.target = stacked.FlatStack([target_actor, target_critic], device, requires_grad=False)
        self.add_networks(actor=actor, critic=critic, target_actor=target_actor, target_critic=target_critic)
        self.actor, self.critic, self.target_actor, self.target_critic = actor, critic, target_actor, target_critic
        self.optimizer: stacked.StackedAdam = stacked.StackedAdam(self.online.flat,
                                                                  [cfg.learner.actor_lr, cfg.learner.critic_lr])
        self.obs_dim = obs_dim
        self.image = stem_images(obs_dim)  # what the forms' stems read; the replay's rows are uint8 for an image
        self.obs_dtype = obs_dtype(obs_dim)
        self._loss = Compiled(self.loss_fn, "eager", device, "loss")
        self._targets = Compiled(self.targets_fn, "eager", device, "targets")

    def actor_critic(self, obs: torch.Tensor, flat: torch.Tensor | None = None,
                     target: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """Actor logits [B, A] and Q-values [B, A] at ``obs`` [B, F], of the online or the target stack."""
        net, stack = self.cfg.network, self.target if target else self.online
        out = stacked.forward(obs, stack.params(flat), net.encoder, net.num_heads, image=self.image)
        return out[0], out[1]

    # ------------------------------------------------------------------ pure functions (compiled when asked)
    def targets_fn(self, target_flat: torch.Tensor, next_obs: torch.Tensor, reward: torch.Tensor,
                   discount: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        """Expected-SARSA targets [M] of M transitions under the target stack ``target_flat``."""
        logits, next_q = self.actor_critic(next_obs, target_flat, target=True)
        return losses.expected_sarsa_target(reward, discount, terminated, logits.softmax(dim=-1), next_q)

    def loss_fn(self, flat: torch.Tensor, obs: torch.Tensor, action: torch.Tensor, behaviour_probs: torch.Tensor,
                y: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """(loss, TD errors [B], stats) of one batch under the online stack ``flat``."""
        lc = self.cfg.learner
        logits, q = self.actor_critic(obs, flat)  # [B, A] each
        q_a = q.gather(1, action.unsqueeze(1)).squeeze(1)
        delta = y - q_a
        critic_loss = losses.critic_loss(delta, w, lc.critic_loss)
        if lc.actor_loss == "all_actions":
            actor_loss, ent = losses.actor_loss_all_actions(logits, q, w, lc.entropy_coef)
        else:
            mu_a = behaviour_probs.gather(1, action.unsqueeze(1)).squeeze(1)
            actor_loss, ent = losses.actor_loss_sampled(logits, action, q, mu_a, w, lc.entropy_coef, lc.ratio_clip)
        stats = {"critic_loss": critic_loss, "actor_loss": actor_loss, "entropy": ent, "q_mean": q_a.mean()}
        return critic_loss + actor_loss, delta, stats

    def compile(self, mode: str) -> None:
        stacked.warm_up(self.obs_dim, self.cfg.network)  # built here, so a compile finds it made (a constant)
        self._loss = Compiled(self.loss_fn, mode, self.device, "loss")
        self._targets = Compiled(self.targets_fn, mode, self.device, "targets", pad_rows=True)
        loss_args, targets_args = self.warm_up_inputs()
        self._loss.warm_up(loss_args, backward=True)
        self._targets.warm_up(targets_args, backward=False)

    def warm_up_inputs(self) -> tuple[tuple, tuple]:
        """Inputs like a run's for ``loss_fn`` and ``targets_fn``, to compile them on: random, of the replay's dtype
        (an image's uint8) and with every value in range (a categorical column's an embedding row)."""
        lc = self.cfg.learner
        b, m = lc.batch_size, lc.batch_size * lc.batches_per_call
        gen = torch.Generator().manual_seed(0)  # the run's torch RNG stays untouched

        def rand(*shape: int) -> torch.Tensor:
            return torch.rand(*shape, generator=gen).to(self.device)

        def rand_obs(rows: int) -> torch.Tensor:
            x = rand(rows, self.obs_dim)
            if self.obs_dtype != np.uint8:
                return x  # a categorical column's [0, 1) reads as its first embedding row
            x = (x * 255).to(torch.uint8)
            for part in parts(self.obs_dim):  # a Dict's uint8 row: its categorical columns index embedding rows
                if cardinalities(part.features):
                    x[:, part.offset:part.offset + part.width] = 0
            return x

        flat = self.online.flat.detach().clone().requires_grad_(True)  # the real gradients stay untouched
        action = torch.zeros(b, dtype=torch.long, device=self.device)
        probs = torch.full((b, self.num_actions), 1.0 / self.num_actions, device=self.device)
        return ((flat, rand_obs(b), action, probs, rand(b), rand(b)),
                (self.target.flat.detach().clone(), rand_obs(m), rand(m), rand(m), rand(m)))

    def compile_status(self) -> str:
        return self._loss.status()

    # ------------------------------------------------------------------ the runtime's contract
    @torch.no_grad()
    def precompute(self, data: TensorBatch, first: int) -> torch.Tensor:
        """Expected-SARSA targets from the target networks, for batches ``first..K-1`` in one pass."""
        next_obs = data.next_obs[first:]
        y = self._targets(self.target.flat, next_obs.reshape(-1, next_obs.shape[-1]), data.reward[first:].reshape(-1),
                          data.discount[first:].reshape(-1), data.terminated[first:].reshape(-1))
        return y.view(next_obs.shape[0], next_obs.shape[1])

    def loss(self, b: TensorBatch, w: torch.Tensor, y: torch.Tensor | None) -> Step:
        assert y is not None
        return Step(*self._loss(self.online.flat, b.obs, b.action, b.behaviour_probs, y, w))

    def apply(self, loss: torch.Tensor) -> bool:
        """Backward, clip the actor's and the critic's rows, Adam; False (nothing applied) when not finite."""
        self.optimizer.zero_grad()
        loss.backward()
        grad = self.online.flat.grad
        assert grad is not None
        norms = stacked.clip_rows_(grad, self.cfg.learner.max_grad_norm)
        if not bool(torch.isfinite(norms).all()):  # a non-finite loss gives non-finite norms too
            self.optimizer.zero_grad()
            return False
        self.optimizer.step()
        return True

    def after_step(self) -> bool:
        return self.soft_update([self.online.flat], [self.target.flat])
