"""What a run reports and when: the evaluation schedule, the progress line, the policy lag. No Ray."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from a2cper_dist.runtime.backends import RunStatus


@dataclass
class EvalSchedule:
    """When the greedy evaluations fall: every ``every`` env steps after the previous one, and at the
    budget's end, so the run's last progress row is an evaluation at (or just past) ``total``."""

    every: int
    total: int
    next: int
    """The env steps at which the next evaluation is due."""

    @classmethod
    def after(cls, last_eval: int, every: int, total: int) -> EvalSchedule:
        """The schedule of a run whose latest evaluation was at ``last_eval`` env steps (0: none yet)."""
        return cls(every, total, min(last_eval + every, total))

    def due(self, env_steps: int) -> bool:
        return env_steps >= self.next

    def evaluated(self, env_steps: int) -> None:
        """An evaluation ran at ``env_steps``: the next one falls ``every`` steps later (or at the end)."""
        self.next = min(env_steps + self.every, self.total)


def progress_line(row: dict[str, Any], replay_size: int) -> str:
    """The line printed at each evaluation, from its progress.csv row (``eval >=`` for an evaluation stopped
    once it could no longer reach the threshold: its mean is a lower bound)."""
    at_least = ">=" if row.get("eval_stopped") else ""
    return (f"[{row['wall_seconds']:7.1f}s] env_steps {row['env_steps']:>8,}  updates {row['updates']:>7,}  "
            f"{row['env_steps_per_second']:>7.0f} steps/s  {row['updates_per_second']:>6.0f} upd/s  "
            f"lag {row['policy_lag']:>5.1f}  eval {at_least}{row['eval_return_mean']:8.2f} ± "
            f"{row['eval_return_std']:6.2f}  train {row['train_return_mean']:8.2f}  replay {replay_size:,}")


def policy_lag(snap: RunStatus) -> float:
    """Mean learner updates since the weights each live worker acts with were published (retired workers,
    whose weights froze when they stopped, are left out; NaN when none is live)."""
    live = [s for i, s in enumerate(snap.workers) if i not in snap.retired]
    return float(np.mean([snap.learner["updates"] - s.weights_updates for s in live])) if live else float("nan")
