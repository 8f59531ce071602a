"""Algorithm plug-ins: ``run.algo`` names one. See ``base`` for what a plug-in provides.

The plug-ins are imported on first use (``get``), so that ``config``, which reads ``algos.defaults``, imports
no algorithm and no torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from a2cper_dist.algos.base import Algorithm

_PLUGINS: dict[str, tuple[str, str]] = {
    "a2cper": ("a2cper", "A2CPER"),
    "dqn": ("dqn", "DQN"),
    "reinforce": ("reinforce", "REINFORCE"),
    "ac": ("ac", "AC"),
    "acer": ("acer", "ACER"),
}
"""Each algorithm's name -> (module in this package, class)."""


def get(name: str) -> type[Algorithm]:
    try:
        module, cls = _PLUGINS[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; expected one of {', '.join(_PLUGINS)}") from None
    return getattr(importlib.import_module(f"a2cper_dist.algos.{module}"), cls)


def __getattr__(name: str) -> Any:
    if name == "ALGORITHMS":
        return {n: get(n) for n in _PLUGINS}
    raise AttributeError(f"module 'a2cper_dist.algos' has no attribute {name!r}")
