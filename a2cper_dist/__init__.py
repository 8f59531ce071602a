"""a2cper_dist: A2CPER on a Ray actor-learner runtime.

``train`` runs what ``python -m a2cper_dist.launch`` runs; ``load_policy`` loads a trained
agent from its run directory. Both import torch and Ray only when called.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"
__all__ = ["__version__", "load_policy", "train"]

if TYPE_CHECKING:
    from a2cper_dist.use.api import load_policy, train


def __getattr__(name: str) -> Any:
    if name in ("train", "load_policy"):
        from a2cper_dist.use import api

        return getattr(api, name)
    raise AttributeError(f"module 'a2cper_dist' has no attribute {name!r}")
