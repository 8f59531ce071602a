"""Prioritized replay: a vectorized sum-tree and the ring storage around it."""

from a2cper_dist.replay.prioritized import PrioritizedReplay, RateLimiter
from a2cper_dist.replay.sumtree import SumTree

__all__ = ["PrioritizedReplay", "RateLimiter", "SumTree"]  # snapshot: a2cper_dist.replay.snapshot
