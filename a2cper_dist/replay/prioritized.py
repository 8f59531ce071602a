"""Ring storage with prioritized sampling and a samples-per-insert rate limiter. No Ray."""

from __future__ import annotations

import numpy as np

from a2cper_dist.config import ReplayConfig
from a2cper_dist.nn.numpy_maths import importance_weights, linear_schedule
from a2cper_dist.replay.rows import PackedRows, make_rows
from a2cper_dist.replay.sumtree import SumTree
from a2cper_dist.runtime.types import SampledBatch, TransitionBatch


class RateLimiter:
    """Keeps ``updates`` within ``tolerance`` of ``ratio * (inserts - min_size)``.

    Inserts wait when the learner lags too far behind, samples wait when it
    runs too far ahead. With ``tolerance >= batches per request`` at least
    one side can always proceed. ``offset`` is added to the target when the
    ratio changes (``set_ratio``, on resume); it is 0 until then.
    """

    def __init__(self, ratio: float, min_size: int, tolerance: float) -> None:
        self.ratio = ratio
        self.min_size = min_size
        self.tolerance = tolerance
        self.inserts = 0
        self.updates = 0
        self.insert_waits = 0
        self.sample_waits = 0
        self.offset = 0.0

    def _lead(self) -> float:
        """How many updates the learner is ahead of where the ratio puts it."""
        return self.updates - self.offset - self.ratio * max(0, self.inserts - self.min_size)

    def set_ratio(self, ratio: float) -> None:
        """Holds the learner to ``ratio`` from now on; the lead it has now carries over.

        Applying the new ratio to every insert so far instead would make a resumed run burst
        (a higher ratio: the inserts wait until the learner has caught up on the past) or stall
        (a lower one: the learner waits until inserts have caught up).
        """
        self.offset += (self.ratio - ratio) * max(0, self.inserts - self.min_size)
        self.ratio = ratio

    def can_insert(self) -> bool:
        return self.inserts < self.min_size or self._lead() >= -self.tolerance

    def can_sample(self, num_batches: int) -> bool:
        return self.inserts >= self.min_size and self._lead() + num_batches <= self.tolerance


class PrioritizedReplay:
    """Preallocated numpy ring of n-step transitions with a sum-tree over priorities.

    Priorities are stored already raised to ``alpha``; new transitions enter
    at ``max_priority``, the largest priority held now (not the largest ever
    seen: one early outlier would otherwise set the priority of every later
    transition for the rest of the run). Beta's schedule starts at ``inserted ==
    beta_anneal_start`` with ``beta_anneal_done`` of the ``beta0`` -> 1 annealing
    done: (0, 0.0) unless ``set_total_env_steps`` moved it.
    """

    def __init__(self, cfg: ReplayConfig, obs_dim: int, num_actions: int, batch_size: int, replay_ratio: float,
                 total_env_steps: int, seed: int = 0, obs_type: type | None = None) -> None:
        """``obs_type``: the dtype of the stored observations (default ``features.obs_dtype(obs_dim)``: uint8
        for an image, a quarter of float32's bytes, else float32; a float32 row with an image part keeps
        that part's columns as uint8: ``rows.make_rows``)."""
        self.cfg = cfg
        self.batch_size = batch_size
        self.total_env_steps = total_env_steps
        cap = cfg.capacity
        self.storage = TransitionBatch(
            obs=make_rows(cap, obs_dim, obs_type),  # type: ignore[arg-type]  # PackedRows reads as an array
            action=np.zeros(cap, np.int64),
            reward=np.zeros(cap, np.float32),
            next_obs=make_rows(cap, obs_dim, obs_type),  # type: ignore[arg-type]
            discount=np.zeros(cap, np.float32),
            terminated=np.zeros(cap, np.float32),
            behaviour_probs=np.zeros((cap, num_actions), np.float32),
        )
        self.beta_anneal_start, self.beta_anneal_done = 0, 0.0
        self.generation = np.full(cap, -1, np.int64)
        self.tree = SumTree(cap)
        self.limiter = RateLimiter(replay_ratio, cfg.min_size, cfg.rate_tolerance)
        self.rng = np.random.default_rng(seed)
        self.inserted = 0
        self.sampled = 0
        self.stale_updates = 0

    @property
    def size(self) -> int:
        return min(self.inserted, self.cfg.capacity)

    @property
    def max_priority(self) -> float:
        """The largest priority of the stored transitions; 1.0 while there are none (or all are 0)."""
        return self.tree.max or 1.0

    @property
    def beta(self) -> float:
        """The importance-weight exponent: ``beta0`` at the start, annealed linearly to 1 at ``total_env_steps``."""
        return self.cfg.beta0 + self._annealed() * (1.0 - self.cfg.beta0)

    def _annealed(self) -> float:
        """The fraction of the ``beta0`` -> 1 annealing done, in [0, 1]."""
        return linear_schedule(self.beta_anneal_done, 1.0, self.total_env_steps - self.beta_anneal_start,
                               self.inserted - self.beta_anneal_start)

    def set_total_env_steps(self, total_env_steps: int) -> None:
        """A new budget (on resume): beta anneals from where it stands now to 1 at the new budget.

        Rescaling the whole schedule instead would make beta jump when the run resumes.
        """
        if total_env_steps == self.total_env_steps:
            return
        self.beta_anneal_start, self.beta_anneal_done = self.inserted, self._annealed()
        self.total_env_steps = total_env_steps

    def add(self, batch: TransitionBatch) -> None:
        n = len(batch)
        self.limiter.inserts += n
        if n > self.cfg.capacity:
            batch = batch.slice(n - self.cfg.capacity, n)
            self.inserted += n - self.cfg.capacity
            n = self.cfg.capacity
        slots = (self.inserted + np.arange(n)) % self.cfg.capacity
        for dst, src in zip(self.storage, batch):
            dst[slots] = src
        self.generation[slots] = self.inserted + np.arange(n)
        # The max over the slots this batch leaves alone: the transitions it overwrites must not count.
        survivors = self.tree.max_of(int(slots[-1]) + 1, self.cfg.capacity - n)
        self.tree.update(slots, np.full(n, survivors or 1.0))
        self.inserted += n

    def sample(self, num_batches: int = 1) -> SampledBatch:
        """K batches of ``batch_size``; indices and weights are [K, B]. Observations stored as ``rows.PackedRows``
        come packed (``rows.Packing``: [K, B, width] uint8), which ``runtime/learner.Learner`` unpacks."""
        k, b = num_batches, self.batch_size
        if self.cfg.prioritized:
            idx = np.stack([self.tree.sample(b, self.rng) for _ in range(k)])
            probs = self.tree.get(idx) / self.tree.total
            weights = np.stack([importance_weights(p, self.size, self.beta) for p in probs])
        else:
            idx = self.rng.integers(0, self.size, size=(k, b))
            weights = np.ones((k, b), np.float32)
        self.limiter.updates += k
        self.sampled += k * b
        # Packed rows go out packed (the learner unpacks them): a quarter of their image's float bytes.
        data = TransitionBatch(*(a.packed(idx) if isinstance(a, PackedRows) else a[idx] for a in self.storage))
        return SampledBatch(data, idx, self.generation[idx], weights, float(self.tree.total))

    def update_priorities(self, indices: np.ndarray, generations: np.ndarray, priorities: np.ndarray) -> int:
        """Sets new priorities (already ``(|delta| + eps) ** alpha``); returns how many were applied.

        Updates for slots overwritten since they were sampled, and non-finite or zero priorities,
        are dropped and counted (``stale_updates``).
        """
        if not self.cfg.prioritized:
            return 0
        indices, generations = np.ravel(indices), np.ravel(generations)
        priorities = np.ravel(priorities).astype(np.float64)
        keep = (self.generation[indices] == generations) & np.isfinite(priorities) & (priorities > 0)
        self.stale_updates += int(np.count_nonzero(~keep))
        if np.any(keep):
            self.tree.update(indices[keep], priorities[keep])
        return int(np.count_nonzero(keep))

    def stats(self) -> dict[str, float]:
        return {
            "size": self.size,
            "capacity": self.cfg.capacity,
            "inserted": self.inserted,
            "sampled": self.sampled,
            "priority_sum": self.tree.total,
            "priority_max": self.max_priority,
            "beta": self.beta,
            "insert_waits": self.limiter.insert_waits,
            "sample_waits": self.limiter.sample_waits,
            "stale_updates": self.stale_updates,
        }
