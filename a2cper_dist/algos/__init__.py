"""Algorithm plug-ins: ``run.algo`` names one. See ``base`` for what a plug-in provides."""

from __future__ import annotations

from a2cper_dist.algos.a2cper import A2CPER
from a2cper_dist.algos.ac import AC
from a2cper_dist.algos.acer import ACER
from a2cper_dist.algos.base import Algorithm
from a2cper_dist.algos.dqn import DQN
from a2cper_dist.algos.reinforce import REINFORCE

ALGORITHMS: dict[str, type[Algorithm]] = {cls.name: cls for cls in (A2CPER, DQN, REINFORCE, AC, ACER)}


def get(name: str) -> type[Algorithm]:
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"unknown algorithm {name!r}; expected one of {', '.join(ALGORITHMS)}") from None
