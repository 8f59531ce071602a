"""Learner: runs an algorithm plug-in's updates on sampled batches, priorities out, weights published. No Ray."""

from __future__ import annotations

import time
from typing import cast

import numpy as np
import torch

from a2cper_dist import algos
from a2cper_dist.algos.base import Algorithm, priorities_or_none
from a2cper_dist.config import Config
from a2cper_dist.nn.policy import numpy_form, state_to_numpy
from a2cper_dist.replay.rows import Packing, packing
from a2cper_dist.runtime import seeding
from a2cper_dist.runtime.types import SampledBatch, TensorBatch, TransitionBatch, Weights
from a2cper_dist.telemetry import heap
from a2cper_dist.telemetry.histogram import UPDATE_SECONDS_BUCKETS, Histogram


def pick_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("learner.device is 'cuda' but torch sees no CUDA device")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


def build_algorithm(cfg: Config, obs_dim: int, num_actions: int, device: torch.device) -> Algorithm:
    """The run's algorithm, its networks initialised from the run's seed (on the CPU, then moved to ``device``): the
    same weights wherever it is built, the learner's process or the driver (``initial_weights``)."""
    torch.manual_seed(seeding.learner_seed(cfg.run.seed))
    return algos.get(cfg.run.algo)(cfg, obs_dim, num_actions, device)


def acting_weights(acting: torch.nn.Module, obs_dim: int, version: int, updates: int) -> Weights:
    """The acting network as a weights version (CPU numpy arrays): its state dict, and the form the workers act
    with (``Weights.acting``)."""
    return Weights(version, updates, state_to_numpy(acting), acting=numpy_form(acting, obs_dim))


def initial_weights(cfg: Config, obs_dim: int, num_actions: int) -> Weights:
    """The acting network a fresh run's learner starts from (``build_algorithm``), as version 0: the driver hands it
    to the env workers, so they step while the learner's process still starts, and the learner's first publication
    (version 1) then replaces it. It is never published (``published_at`` 0: no adoption lag counts it). The
    caller's torch RNG is left as it was."""
    with torch.random.fork_rng(devices=[]):
        acting = build_algorithm(cfg, obs_dim, num_actions, torch.device("cpu")).acting
    return acting_weights(acting, obs_dim, version=0, updates=0)


class Learner:
    """Owns the algorithm (its networks and optimizer) and the counters the driver reports."""

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int, auto_compile: str = "eager") -> None:
        """``auto_compile`` is what ``learner.compile: auto`` means here (the Ray shell: ``background``)."""
        self.cfg = cfg
        self.obs_dim = obs_dim
        self.packing = packing(obs_dim)  # the replay's split rows come packed: uint8, where rows are float32
        torch.set_num_threads(cfg.learner.torch_threads)
        heap.fix_mmap_threshold(cfg.learner.malloc_mmap_threshold)
        self.device = pick_device(cfg.learner.device)
        self.algo: Algorithm = build_algorithm(cfg, obs_dim, num_actions, self.device)
        mode = cfg.learner.compile
        self.algo.compile(auto_compile if mode == "auto" else mode)
        self.weights_version = 0
        self.busy_seconds = 0.0
        self.skipped_updates = 0
        self.update_seconds = Histogram(UPDATE_SECONDS_BUCKETS)
        self.metrics: dict[str, float] = {}

    @property
    def updates(self) -> int:
        return self.algo.updates

    def _tensors(self, data: TransitionBatch) -> TensorBatch:
        """The batch as tensors on the learner's device; the replay's split rows come packed (``rows.Packing``) and
        are unpacked here. Copies on a CPU learner: numpy's (several times torch.tensor's speed on wide rows; Ray's
        arrays are read-only), none for the rows just unpacked."""
        packing = self.packing if data.obs.dtype == np.uint8 else None  # a split observation's rows are float32
        if self.device.type != "cpu":
            tensors = TensorBatch(*(torch.tensor(a, device=self.device) for a in data))
            if packing is None:
                return tensors
            return tensors.with_obs(self._unpack(tensors.obs), self._unpack(tensors.next_obs))
        fresh = data.with_obs(np.array(data.obs), np.array(data.next_obs)) if packing is None \
            else data.with_obs(packing.unpack(data.obs), packing.unpack(data.next_obs))
        return TensorBatch(*(torch.from_numpy(a if a is fresh.obs or a is fresh.next_obs else np.array(a))
                             for a in fresh))

    def _unpack(self, packed: torch.Tensor) -> torch.Tensor:
        """``rows.Packing.unpack`` on the learner's device: [..., width] uint8 -> [..., F] float32."""
        p = cast(Packing, self.packing)
        got = (packed[..., :p.num_bytes], packed[..., p.num_bytes:].contiguous().view(torch.float32))
        out = torch.empty((*packed.shape[:-1], p.num_features), dtype=torch.float32, device=packed.device)
        for (a, b), (c, d), which in p.columns():
            out[..., a:b] = got[which][..., c:d]
        return out

    def update(self, sampled: SampledBatch) -> np.ndarray | None:
        """Runs one update per batch in ``sampled``; returns new priorities [K, B] (None when on-policy).

        A batch whose loss or gradient is not finite is skipped (never applied, counted) and
        gets NaN priorities, which the replay drops.
        """
        t0 = time.perf_counter()
        weights = torch.tensor(sampled.weights, device=self.device)
        result = self.algo.update(self._tensors(sampled.data), weights)
        self.skipped_updates += result.skipped
        self.metrics = {**result.stats, "importance_weight_mean": float(sampled.weights.mean())}
        elapsed = time.perf_counter() - t0
        self.busy_seconds += elapsed
        k_total = weights.shape[0]
        self.update_seconds.observe(np.full(k_total, elapsed / k_total))
        return priorities_or_none(self.algo, result.delta.cpu().numpy())

    def stats(self) -> dict:
        """Counters and the latest losses, for the driver."""
        return {"updates": self.updates, "weights_version": self.weights_version, "busy_seconds": self.busy_seconds,
                "skipped_updates": self.skipped_updates, "algo": self.cfg.run.algo,
                "device": str(self.device), "compile": self.algo.compile_status(),
                "update_seconds": self.update_seconds.to_dict(), **self.metrics}

    def publish(self) -> Weights:
        """The acting network as a new weights version (``acting_weights``)."""
        self.weights_version += 1
        return acting_weights(self.algo.acting, self.obs_dim, self.weights_version, self.updates)

    def should_publish(self, updates_before: int) -> bool:
        every = self.cfg.learner.publish_every
        return self.updates // every > updates_before // every
