"""EnvWorker: steps a vector env with batched inference, emits n-step chunks. No Ray."""

from __future__ import annotations

import time

import numpy as np
import torch

from a2cper_dist import algos
from a2cper_dist.algos.base import softmax_behaviour
from a2cper_dist.config import Config
from a2cper_dist.nn.policy import ActingPolicy
from a2cper_dist.runtime import seeding
from a2cper_dist.runtime.envs import check_env, make_vector_env
from a2cper_dist.runtime.nstep import NStepBuilder
from a2cper_dist.runtime.types import EpisodeStats, TransitionBatch, Weights


class EnvWorker:
    """One worker's envs, its actor copy and its n-step builder.

    ``step`` advances every env by one step; ``take_chunks`` hands out the
    finished transitions in chunks of exactly ``chunk_size``.
    """

    def __init__(self, cfg: Config, worker_index: int, segment: int = 0, start_env_steps: int = 0,
                 incarnation: int = 0) -> None:
        """``segment`` (times the run was resumed) and ``incarnation`` (0, or a restarted actor's own
        number) pick other seeds (``seeding``), so no resumed run or restarted worker replays earlier
        episodes; ``start_env_steps`` is how far the run already got (schedules such as DQN's epsilon go
        on from there)."""
        torch.set_num_threads(1)
        self.cfg = cfg
        self.index = worker_index
        info = check_env(cfg.run.env_id)
        self.encode = info.encoder
        self.action_start = info.action_start
        e = cfg.worker.envs_per_worker
        self.seed, torch_seed, env_seeds = seeding.worker_seeds(cfg.run.seed, worker_index, segment, incarnation, e)
        self.envs = make_vector_env(cfg.run.env_id, e, cfg.worker.vector_env)
        torch.manual_seed(torch_seed)
        algo = algos.get(cfg.run.algo)
        behaviour = algo.behaviour(cfg)
        self.start_env_steps = start_env_steps
        probs_fn = None if behaviour is softmax_behaviour else (lambda out: behaviour(out, self.run_env_steps()))
        self.policy = ActingPolicy(algo.build_acting(cfg.network, info.encoder.dim, info.num_actions), self.seed,
                                   probs_fn=probs_fn)
        self.builder = NStepBuilder(e, info.encoder.dim, algo.n_step(cfg, info), cfg.learner.gamma, info.num_actions)
        raw, _ = self.envs.reset(seed=env_seeds)
        self.obs = self.encode(raw)
        self.just_ended = np.zeros(e, bool)
        self.episode_return = np.zeros(e)
        self.episode_length = np.zeros(e, np.int64)
        self.pending: list[TransitionBatch] = []
        self.pending_len = 0
        self.env_steps = 0
        self.weights_version = -1
        self.weights_updates = 0
        self._returns: list[float] = []
        self._lengths: list[int] = []
        self._episodes = 0
        self.rejected = 0
        self.first_step_at = 0.0
        self._adoptions: list[tuple[int, float]] = []

    def run_env_steps(self) -> int:
        """The run's env steps so far, estimated from this worker's (workers step at about the same rate)."""
        return self.start_env_steps + self.env_steps * self.cfg.worker.num_workers

    def set_weights(self, weights: Weights) -> bool:
        """Adopts ``weights`` if newer than the current ones; returns whether it did."""
        if weights.version <= self.weights_version:
            return False
        self.policy.load(weights.state)
        self.weights_version, self.weights_updates = weights.version, weights.updates
        if weights.published_at:
            self._adoptions.append((weights.version, time.time() - weights.published_at))
        return True

    def step(self) -> int:
        """One step of every env; returns the env steps that were transitions."""
        if not self.first_step_at:
            self.first_step_at = time.time()
        actions, mu = self.policy.sample(self.obs)
        raw, reward, terminated, truncated, _ = self.envs.step(actions + self.action_start)
        next_obs = self.encode(raw)
        valid = ~self.just_ended
        batch = self.builder.add(self.obs, actions, reward, next_obs, terminated, truncated, mu, valid)
        if batch is not None:
            batch = self._finite(batch)
            self.pending.append(batch)
            self.pending_len += len(batch)
        self.episode_return += np.where(valid, reward, 0.0)
        self.episode_length += valid
        done = valid & (terminated | truncated)
        for e in np.flatnonzero(done):
            self._returns.append(float(self.episode_return[e]))
            self._lengths.append(int(self.episode_length[e]))
        self._episodes += int(done.sum())
        self.episode_return[done] = 0.0
        self.episode_length[done] = 0
        self.just_ended = done
        self.obs = next_obs
        steps = int(valid.sum())
        self.env_steps += steps
        return steps

    def _finite(self, batch: TransitionBatch) -> TransitionBatch:
        """Drops (and counts) transitions with a NaN or infinite observation or reward."""
        ok = np.isfinite(batch.obs).all(axis=1) & np.isfinite(batch.next_obs).all(axis=1) & np.isfinite(batch.reward)
        if ok.all():
            return batch
        self.rejected += int(np.count_nonzero(~ok))
        return TransitionBatch(*(a[ok] for a in batch))

    def take_chunks(self) -> list[TransitionBatch]:
        """Finished transitions in chunks of exactly ``chunk_size``; the rest waits."""
        size = self.cfg.worker.chunk_size
        if self.pending_len < size:
            return []
        data = TransitionBatch.concat(self.pending)
        whole = (len(data) // size) * size
        chunks = [data.slice(i, i + size) for i in range(0, whole, size)]
        rest = data.slice(whole, len(data))
        self.pending = [rest] if len(rest) else []
        self.pending_len = len(rest)
        return chunks

    def stats(self) -> EpisodeStats:
        """Counters and the episodes finished since the last call."""
        out = EpisodeStats(self.env_steps, self._episodes, self._returns, self._lengths,
                           self.weights_version, self.weights_updates, self.rejected, self.first_step_at,
                           tuple(self._adoptions))
        self._returns, self._lengths, self._adoptions = [], [], []
        return out

    def close(self) -> None:
        self.envs.close()
