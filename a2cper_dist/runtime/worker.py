"""EnvWorker: steps a vector env with batched inference, emits n-step chunks. No Ray, no torch.

It acts in numpy with the arrays each weights version carries (``Weights.acting``), so a worker's
process never imports torch (``tests/unit/test_worker.py`` checks it): a run starts sooner.
"""

from __future__ import annotations

import time
from typing import cast

import numpy as np

from a2cper_dist.algos import acting
from a2cper_dist.algos.defaults import ON_POLICY
from a2cper_dist.config import Config
from a2cper_dist.nn.features import stem_images
from a2cper_dist.nn.numpy_net import NumpyPolicy
from a2cper_dist.replay.rows import packing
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
        self.cfg = cfg
        self.index = worker_index
        info = check_env(cfg.run.env_id, cfg.env)
        self.encode = info.encoder
        self.action_start = info.action_start
        e = cfg.worker.envs_per_worker
        self.seed, env_seeds = seeding.worker_seeds(cfg.run.seed, worker_index, segment, incarnation, e)
        self.envs = make_vector_env(cfg.run.env_id, e, cfg.worker.vector_env, cfg.env)
        behaviour = acting.behaviour(cfg)
        self.start_env_steps = start_env_steps
        probs_fn = None if behaviour is acting.softmax_behaviour else (lambda out: behaviour(out, self.run_env_steps()))

        def make_policy(seed: int) -> NumpyPolicy:
            return NumpyPolicy(cfg.network.encoder, cfg.network.num_heads, info.num_actions, seed, probs_fn,
                               stem_images(info.encoder.dim))

        self._make_policy = make_policy
        self.policy = make_policy(self.seed)
        self.old_policy: NumpyPolicy | None = None
        """``staleness=episode``: the weights the envs still in an episode begun before ``policy`` act with."""
        # A float32 row with uint8 columns goes to the replay packed (rows.Packing); the on-policy queue takes rows.
        self.packing = packing(info.encoder.dim) if cfg.run.algo not in ON_POLICY else None
        self.builder = NStepBuilder(e, info.encoder.dim, acting.n_step(cfg, info), cfg.learner.gamma, info.num_actions)
        raw, _ = self.envs.reset(seed=cast("list[int | None]", env_seeds))
        self.obs = self.encode(raw)
        self.just_ended = np.zeros(e, bool)
        self.episode_return = np.zeros(e)
        self.episode_length = np.zeros(e, np.int64)
        self.pending: list[TransitionBatch] = []
        self.pending_len = 0
        self.env_steps = 0
        self.on_new = np.ones(e, bool)
        """Which envs act with ``policy`` (the others, mid-episode, with ``old_policy``)."""
        self.newest_version, self.newest_updates = -1, 0
        self.old_version, self.old_updates = -1, 0
        self.weights_version = -1
        self.weights_updates = 0
        """The oldest weights any env acts with (what the policy lag counts)."""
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
        """Adopts ``weights`` for every env if newer than the current ones; returns whether it did."""
        if weights.version <= self.newest_version:
            return False
        self.policy.load(acting_form(weights))
        self.newest_version, self.newest_updates = weights.version, weights.updates
        self.on_new[:] = True
        self._refresh_versions()
        self._adopted(weights)
        return True

    def offer_at_episode_ends(self, weights: Weights) -> bool:
        """``staleness=episode``: each env adopts ``weights`` at its own episode end (at once if its
        episode just ended), so no episode mixes two versions. Two versions act at most: while an env
        still acts with the older one, newer weights wait (False: offer them again later)."""
        if weights.version <= self.newest_version:
            return True
        if self.old_policy is not None and not self.on_new.all():
            return False
        spare = self.old_policy if self.old_policy is not None else self._make_policy(self.seed + 1)
        self.old_policy, self.old_version, self.old_updates = self.policy, self.newest_version, self.newest_updates
        self.policy = spare
        self.policy.load(acting_form(weights))
        self.newest_version, self.newest_updates = weights.version, weights.updates
        self.on_new = self.just_ended.copy()
        self._refresh_versions()
        self._adopted(weights)
        return True

    def _adopted(self, weights: Weights) -> None:
        """Records how long ``weights`` took from publication to this worker (the adoption lag)."""
        if weights.published_at:
            self._adoptions.append((weights.version, time.time() - weights.published_at))

    def env_versions(self) -> np.ndarray:
        """[E] the weights version each env acts with."""
        return np.where(self.on_new, self.newest_version, self.old_version)

    def _refresh_versions(self) -> None:
        if self.on_new.all():
            self.weights_version, self.weights_updates = self.newest_version, self.newest_updates
        else:
            self.weights_version, self.weights_updates = self.old_version, self.old_updates

    def _sample(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Actions [E] and mu [E, A], each env from the weights it acts with."""
        if self.old_policy is None or self.on_new.all():
            return self.policy.sample(obs)
        new, old = np.flatnonzero(self.on_new), np.flatnonzero(~self.on_new)
        a_new, mu_new = self.policy.sample(obs[new])
        a_old, mu_old = self.old_policy.sample(obs[old])
        actions = np.empty(len(obs), np.int64)
        mu = np.empty((len(obs), mu_old.shape[1]), np.float32)
        actions[new], mu[new], actions[old], mu[old] = a_new, mu_new, a_old, mu_old
        return actions, mu

    def step(self) -> int:
        """One step of every env; returns the env steps that were transitions."""
        if not self.first_step_at:
            self.first_step_at = time.time()
        actions, mu = self._sample(self.obs)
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
        if not self.on_new.all():
            self.on_new |= done  # the next episode of each env that ended acts with the newer weights
            self._refresh_versions()
        self.obs = next_obs
        steps = int(valid.sum())
        self.env_steps += steps
        return steps

    def _finite(self, batch: TransitionBatch) -> TransitionBatch:
        """Drops (and counts) transitions with a NaN or infinite observation or reward."""
        ok = np.isfinite(batch.reward)
        if batch.obs.dtype.kind == "f":  # an image's uint8 values are always finite
            ok &= np.isfinite(batch.obs).all(axis=1) & np.isfinite(batch.next_obs).all(axis=1)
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
        chunks = [self._packed(data.slice(i, i + size)) for i in range(0, whole, size)]
        rest = data.slice(whole, len(data))
        self.pending = [rest] if len(rest) else []
        self.pending_len = len(rest)
        return chunks

    def _packed(self, chunk: TransitionBatch) -> TransitionBatch:
        if self.packing is None:
            return chunk
        return chunk.with_obs(self.packing.pack(chunk.obs), self.packing.pack(chunk.next_obs))

    def stats(self) -> EpisodeStats:
        """Counters and the episodes finished since the last call."""
        out = EpisodeStats(self.env_steps, self._episodes, self._returns, self._lengths,
                           self.weights_version, self.weights_updates, self.rejected, self.first_step_at,
                           tuple(self._adoptions))
        self._returns, self._lengths, self._adoptions = [], [], []
        return out

    def close(self) -> None:
        self.envs.close()


def acting_form(weights: Weights) -> dict[str, np.ndarray]:
    """The arrays a worker acts with, which the learner computed (``Weights.acting``).

    Raises:
        ValueError: weights published without them (an acting network ``nn.forms`` has no numpy form of).
    """
    if weights.acting is None:
        raise ValueError(f"weights version {weights.version} carry no numpy acting form (Weights.acting): the env "
                         "workers act only with networks that nn/forms.py knows (attention or mlp encoders)")
    return weights.acting
