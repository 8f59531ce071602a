"""Learner: the A2CPER update on prioritized batches, priorities out, weights published. No Ray."""

from __future__ import annotations

import copy
import time

import numpy as np
import torch

from a2cper_dist import losses
from a2cper_dist.config import Config
from a2cper_dist.histogram import UPDATE_SECONDS_BUCKETS, Histogram
from a2cper_dist.policy import build_actor, build_critic, state_to_numpy
from a2cper_dist.types import SampledBatch, TransitionBatch, Weights


def pick_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("learner.device is 'cuda' but torch sees no CUDA device")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


class Learner:
    """Owns actor, critic, their Polyak targets and the optimizer."""

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int) -> None:
        self.cfg = cfg
        lc = cfg.learner
        torch.set_num_threads(lc.torch_threads)
        torch.manual_seed(cfg.run.seed)
        self.device = pick_device(lc.device)
        self.actor = build_actor(cfg.network, obs_dim, num_actions).to(self.device)
        self.critic = build_critic(cfg.network, obs_dim, num_actions).to(self.device)
        self.target_actor = copy.deepcopy(self.actor).requires_grad_(False)
        self.target_critic = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        # One Adam with a group per network: Adam is per-parameter, so this is two optimizers
        # that share one step call.
        self.optimizer = torch.optim.Adam(
            [{"params": self.actor_params, "lr": lc.actor_lr}, {"params": self.critic_params, "lr": lc.critic_lr}],
            fused=True,
        )
        self.updates = 0
        self.weights_version = 0
        self.busy_seconds = 0.0
        self.skipped_updates = 0
        self.update_seconds = Histogram(UPDATE_SECONDS_BUCKETS)
        self.metrics: dict[str, float] = {}

    def _tensors(self, data: TransitionBatch) -> TransitionBatch:
        return TransitionBatch(*(torch.tensor(a, device=self.device) for a in data))  # copies: Ray arrays are read-only

    def update(self, sampled: SampledBatch) -> np.ndarray:
        """Runs one update per batch in ``sampled``; returns new priorities [K, B].

        Targets for the remaining batches are computed in one forward pass and
        recomputed only after the target networks move, so with
        ``target_update_period`` a multiple of K each call computes them once.
        """
        t0 = time.perf_counter()
        rc = self.cfg.replay
        data = self._tensors(sampled.data)
        weights = torch.tensor(sampled.weights, device=self.device)
        k_total = weights.shape[0]
        deltas = []
        sums = np.zeros(4)
        targets, first = None, 0
        for k in range(k_total):
            if targets is None:
                targets, first = self._targets(data, k), k
            batch = TransitionBatch(*(a[k] for a in data))
            delta, stats, targets_moved = self._update_one(batch, weights[k], targets[k - first])
            deltas.append(delta)
            sums += np.nan_to_num(stats)
            if targets_moved:
                targets = None
        delta = torch.stack(deltas).cpu().numpy()
        self.metrics = {"critic_loss": sums[0] / k_total, "actor_loss": sums[1] / k_total,
                        "entropy": sums[2] / k_total, "q_mean": sums[3] / k_total,
                        "importance_weight_mean": float(sampled.weights.mean())}
        elapsed = time.perf_counter() - t0
        self.busy_seconds += elapsed
        self.update_seconds.observe(np.full(k_total, elapsed / k_total))
        return losses.priorities(delta, rc.eps, rc.alpha)

    @torch.no_grad()
    def _targets(self, data: TransitionBatch, first: int) -> torch.Tensor:
        """Expected-SARSA targets [K - first, B] for batches ``first..K-1`` in one pass."""
        next_obs = data.next_obs[first:]
        flat = next_obs.reshape(-1, next_obs.shape[-1])
        next_probs = self.target_actor(flat).softmax(dim=-1)
        next_q = self.target_critic(flat)
        y = losses.expected_sarsa_target(data.reward[first:].reshape(-1), data.discount[first:].reshape(-1),
                                         data.terminated[first:].reshape(-1), next_probs, next_q)
        return y.view(next_obs.shape[0], next_obs.shape[1])

    def _update_one(self, b: TransitionBatch, w: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, np.ndarray, bool]:
        """One gradient step on both networks; returns (TD errors [B], stats, whether targets moved)."""
        lc = self.cfg.learner
        q = self.critic(b.obs)  # [B, A]
        q_a = q.gather(1, b.action.unsqueeze(1)).squeeze(1)
        delta = y - q_a
        critic_loss = losses.critic_loss(delta, w, lc.critic_loss)
        logits = self.actor(b.obs)
        if lc.actor_loss == "all_actions":
            actor_loss, ent = losses.actor_loss_all_actions(logits, q, w, lc.entropy_coef)
        else:
            actor_loss, ent = losses.actor_loss_sampled(logits, b.action, q, b.behaviour_prob, w,
                                                        lc.entropy_coef, lc.ratio_clip)
        self.optimizer.zero_grad(set_to_none=True)
        loss = critic_loss + actor_loss
        loss.backward()
        if lc.max_grad_norm > 0:
            norms = torch.stack([
                torch.nn.utils.clip_grad_norm_(self.actor_params, lc.max_grad_norm, foreach=True),
                torch.nn.utils.clip_grad_norm_(self.critic_params, lc.max_grad_norm, foreach=True)])
            finite = bool(torch.isfinite(norms).all())  # a non-finite loss gives non-finite norms too
        else:
            finite = bool(torch.isfinite(loss))
        if not finite:  # never apply it; NaN priorities are dropped by the replay
            self.optimizer.zero_grad(set_to_none=True)
            self.skipped_updates += 1
            nan = torch.full_like(delta, float("nan"))
            return nan, np.full(4, np.nan), False
        self.optimizer.step()
        self.updates += 1
        moved = self.updates % lc.target_update_period == 0
        if moved:
            losses.polyak_update(self.actor_params, self.target_actor.parameters(), lc.tau)
            losses.polyak_update(self.critic_params, self.target_critic.parameters(), lc.tau)
        stats = torch.stack([critic_loss.detach(), actor_loss.detach(), ent.detach(), q_a.detach().mean()])
        return delta.detach(), stats.cpu().numpy(), moved

    def stats(self) -> dict:
        """Counters and the latest losses, for the driver."""
        return {"updates": self.updates, "weights_version": self.weights_version, "busy_seconds": self.busy_seconds,
                "skipped_updates": self.skipped_updates,
                "device": str(self.device), "update_seconds": self.update_seconds.to_dict(), **self.metrics}

    def publish(self) -> Weights:
        """The current actor as a new weights version (CPU numpy arrays)."""
        self.weights_version += 1
        return Weights(self.weights_version, self.updates, state_to_numpy(self.actor))

    def should_publish(self, updates_before: int) -> bool:
        every = self.cfg.learner.publish_every
        return self.updates // every > updates_before // every
