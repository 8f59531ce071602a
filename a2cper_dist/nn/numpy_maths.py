"""A2CPER's maths on numpy arrays, outside the gradient step: priorities, importance weights, schedules, discounts.

Pure functions, no torch: the env workers (n-step discounts) and the replay actor (priorities'
importance weights, beta's schedule) use them, and their processes never import torch.
"""

from __future__ import annotations

import numpy as np


def priorities(delta: np.ndarray, eps: float, alpha: float) -> np.ndarray:
    """New priorities ``(|delta| + eps) ** alpha`` (paper eq. 4)."""
    return (np.abs(delta) + eps) ** alpha


def importance_weights(probabilities: np.ndarray, size: int, beta: float) -> np.ndarray:
    """``w_i = (N * P(i)) ** -beta / max_j w_j`` over the sampled batch."""
    w = (size * probabilities) ** (-beta)
    return (w / w.max()).astype(np.float32)


def linear_schedule(start: float, end: float, duration: int, t: float) -> float:
    """Moves linearly from ``start`` to ``end`` over ``duration`` steps, then stays at ``end``."""
    if duration <= 0:
        return end
    frac = min(max(t / duration, 0.0), 1.0)
    return start + frac * (end - start)


def n_step_discounts(gamma: float, n: int) -> np.ndarray:
    """[n + 1] powers of gamma, ``gamma ** k`` for k = 0..n."""
    return gamma ** np.arange(n + 1, dtype=np.float64)
