"""An optional TensorBoard writer: the scalars of progress.csv and the learner's losses, per evaluation.

Needs the ``tensorboard`` extra (``pip install -e ".[tensorboard]"``). Tags are
``progress/<progress.csv column>`` and ``learner/<stat>`` (``actor_loss``, ``critic_loss``,
``entropy``, ... as the algorithm reports them); the step is ``env_steps``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from a2cper_dist.persist.rundir import PROGRESS_FIELDS

INSTALL_HINT = 'TensorBoard logging needs the tensorboard extra: pip install -e ".[tensorboard]"'
LEARNER_SKIP = {"updates", "weights_version", "busy_seconds", "skipped_updates", "algo", "device", "update_seconds"}
"""Learner stats that are counters or labels, not losses (progress.csv and /metrics have them)."""


def available() -> bool:
    """True when ``torch.utils.tensorboard`` can be imported (the ``tensorboard`` package is installed)."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError:
        return False
    return True


def scalars_of(row: Mapping[str, Any], learner: Mapping[str, Any]) -> dict[str, float]:
    """The tags and values written for one progress row and the learner's latest stats.

    Args:
        row: one progress.csv row (``env_steps`` is the step, not a scalar).
        learner: the learner's stats (its losses and the like; counters and labels are left out).

    Returns:
        ``{"progress/<field>": value, "learner/<stat>": value}``, finite numbers only.
    """
    out = {f"progress/{k}": float(row[k]) for k in PROGRESS_FIELDS if k != "env_steps" and k in row}
    out.update({f"learner/{k}": float(v) for k, v in learner.items()
                if k not in LEARNER_SKIP and isinstance(v, numbers.Real) and not isinstance(v, bool)})
    return {k: v for k, v in out.items() if math.isfinite(v)}


class ScalarWriter:
    """Writes ``scalars_of`` each evaluation to an event file in ``log_dir``."""

    def __init__(self, log_dir: str | Path) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise ImportError(INSTALL_HINT) from None
        self.writer = SummaryWriter(log_dir=str(log_dir))

    def write(self, row: Mapping[str, Any], learner: Mapping[str, Any]) -> None:
        step = int(row["env_steps"])
        for tag, value in scalars_of(row, learner).items():
            self.writer.add_scalar(tag, value, global_step=step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
