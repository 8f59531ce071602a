"""The env workers' supervision: incarnations, counters carried across restarts, retirement, the budget.

A plain class (no Ray): the Ray backend feeds it what each worker's stats call returned, or
that the call failed or has not answered, and carries out what it asks for: restart a worker
(its loop died, or it stopped answering), or give a worker's current incarnation a new budget.

The budget is global: worker ``i`` owns a share of ``run.total_env_steps`` over all its
incarnations; a restarted incarnation gets what its predecessors left of that share, and the
unspent share of a retired worker goes to the live ones, so the shares always add up to the
total and the driver's wait for the total always ends.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

from a2cper_dist.runtime.types import EpisodeStats

RETIRE_FACTOR, RETIRE_MIN_S = 4, 60.0
"""A worker neither answering nor dead for ``max(4 * unhealthy_after_s, 60 s)`` is retired: long enough for
Ray to re-create an actor on a loaded machine (a restart waits for a new process to import torch)."""


def split(total: int, parts: int) -> list[int]:
    """``total`` in ``parts`` integers that differ by at most one and add up to it (the first ones larger)."""
    base, extra = divmod(max(total, 0), parts)
    return [base + (i < extra) for i in range(parts)]


@dataclass
class _Worker:
    share: int
    """Env steps this worker is to take, over all its incarnations."""
    incarnation: str | None = None
    raw: EpisodeStats = field(default_factory=lambda: EpisodeStats(0, 0, [], [], -1, 0))
    """The current incarnation's own counters, as it last reported them."""
    steps_before: int = 0
    episodes_before: int = 0
    rejected_before: int = 0
    """What earlier incarnations counted: added to the current one's counters."""
    restarts: int = 0
    retired: bool = False
    killed: bool = False
    """Retired and its actor killed for good (asked once)."""
    error: str | None = None
    last_seen: float = 0.0
    failing_since: float | None = None
    cause: str | None = None
    """Why it was last restarted (a failed loop's error, or silence): named again if it is retired."""
    restart_pending: bool = False
    loop_failed: bool = False
    """The pending restart is for a loop that failed while its process answers (not for silence)."""
    restarted_from: str | None = None
    """The incarnation a restart was last asked for (one restart per incarnation)."""
    budget_sent: tuple[str | None, int] | None = None

    @property
    def env_steps(self) -> int:
        return self.steps_before + self.raw.env_steps

    def budget(self) -> int:
        """What the current incarnation may step in all (its own counter counts from 0)."""
        return max(self.share - self.steps_before, 0)


class Supervisor:
    """What the driver knows of the env workers, and what it asks the backend to do about them.

    Args:
        num_workers: the workers, indexed from 0.
        total_env_steps: the budget the workers share (steps already taken before a resume excluded).
        unhealthy_after_s: a worker that does not answer for this long is reported, and restarted
            (a hung process is killed so Ray re-creates it); one that Ray reports dead (its
            restarts spent) is retired, as is one that neither answers nor dies for ``retire_after_s``.
        clock: seconds, monotonic (injected by the tests).
    """

    def __init__(self, num_workers: int, total_env_steps: int, unhealthy_after_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.unhealthy_after_s = unhealthy_after_s
        self.retire_after_s = max(RETIRE_FACTOR * unhealthy_after_s, RETIRE_MIN_S)
        now = clock()
        self.workers = [_Worker(share, last_seen=now) for share in split(total_env_steps, num_workers)]
        self.events: list[str] = []
        """Lines for the driver's log: each restart, retirement and failed loop, once."""

    # -- what the backend saw ---------------------------------------------------------------

    def answered(self, i: int, stats: EpisodeStats, error: str | None, loop_alive: bool, incarnation: str) -> None:
        """Worker ``i`` answered its stats call."""
        w = self.workers[i]
        w.failing_since, w.last_seen = None, self.clock()
        if w.incarnation is not None and incarnation != w.incarnation:
            w.restarts += 1  # Ray re-created the actor: its counters begin again at 0
            w.steps_before += w.raw.env_steps
            w.episodes_before += w.raw.episodes
            w.rejected_before += w.raw.rejected
            self.events.append(f"worker {i} restarted ({w.restarts} restart(s))")
        if incarnation != w.incarnation and w.incarnation is not None and not error:
            w.error = None  # the new incarnation runs: the old one's trouble is in the events
        w.incarnation = incarnation
        w.raw = stats  # the incarnation's totals; returns/lengths: the episodes since its previous answer
        if error and not loop_alive:
            self._ask_restart(i, f"loop failed: {error}", loop_failed=True)

    def failed(self, i: int, reason: str, dead: bool) -> None:
        """A call to worker ``i`` raised: the actor is ``dead`` for good (its restarts are spent: it is
        retired now), or unavailable for a while (restarting, or its node is unreachable: it is
        retired only once that has lasted ``retire_after_s``)."""
        w = self.workers[i]
        now = self.clock()
        if w.failing_since is None:
            w.failing_since = now
        if not w.retired and (dead or now - w.failing_since > self.retire_after_s):
            self._retire(i, f"retired after {w.restarts} restart(s): {reason}"
                            + (f" (it was restarted because: {w.cause})" if w.cause else ""))

    # -- what the backend is asked to do ----------------------------------------------------

    def to_restart(self, asked_since: list[float | None]) -> list[int]:
        """Workers to restart now: their loop died, or their stats call has gone unanswered for
        ``unhealthy_after_s`` (``asked_since[i]``: when the pending call was sent, or None)."""
        now = self.clock()
        for i, w in enumerate(self.workers):
            if w.retired or asked_since[i] is None:
                continue
            silent = min(now - cast(float, asked_since[i]), now - w.last_seen)  # not None: skipped above
            if silent > self.retire_after_s and w.restarted_from == w.incarnation:  # the restart did not help
                self._retire(i, f"retired after {w.restarts} restart(s): not answering for {silent:.0f} s"
                                + (f" (it was restarted because: {w.cause})" if w.cause else ""))
            elif silent > self.unhealthy_after_s:
                self._ask_restart(i, f"not answering for {silent:.0f} s")
        return [i for i, w in enumerate(self.workers) if w.restart_pending and not w.retired]

    def restart_sent(self, i: int) -> None:
        """The backend asked Ray to restart worker ``i``."""
        w = self.workers[i]
        w.restart_pending, w.restarted_from = False, w.incarnation

    def _ask_restart(self, i: int, reason: str, loop_failed: bool = False) -> None:
        w = self.workers[i]
        if w.retired or w.restart_pending or w.restarted_from == w.incarnation:
            return
        w.restart_pending, w.error, w.cause, w.loop_failed = True, reason, reason, loop_failed
        self.events.append(f"worker {i} {reason}: restarting it")

    def to_kill(self) -> list[int]:
        """Retired workers whose actors are still to be killed for good (no restart): one cut off by a
        partition may come back and step on, with its share already given to the live workers."""
        return [i for i, w in enumerate(self.workers) if w.retired and not w.killed]

    def kill_sent(self, i: int) -> None:
        """The backend killed retired worker ``i`` (and told the replay to drop its pushes)."""
        self.workers[i].killed = True

    def budgets(self) -> list[tuple[int, int]]:
        """(worker, budget of its current incarnation) for each worker whose budget changed since last sent."""
        out = []
        for i, w in enumerate(self.workers):
            if w.retired or w.incarnation is None:
                continue
            want = (w.incarnation, w.budget())
            if want != w.budget_sent:
                out.append((i, want[1]))
        return out

    def budget_sent(self, i: int, budget: int) -> None:
        w = self.workers[i]
        w.budget_sent = (w.incarnation, budget)

    # -- what the driver reads -------------------------------------------------------------

    def stats(self) -> list[EpisodeStats]:
        """Each worker's counters over all its incarnations; the episodes since the previous call."""
        out = []
        for w in self.workers:
            s = w.raw
            out.append(s._replace(env_steps=w.env_steps, episodes=w.episodes_before + s.episodes,
                                  rejected=w.rejected_before + s.rejected))
            w.raw = s._replace(returns=[], lengths=[])  # report each episode once
        return out

    def unhealthy(self) -> list[int]:
        now = self.clock()
        return [i for i, w in enumerate(self.workers) if not w.retired and now - w.last_seen > self.unhealthy_after_s]

    def errors(self) -> list[str]:
        return [f"worker {i}: {w.error}" for i, w in enumerate(self.workers) if w.error]

    def alive(self) -> int:
        return sum(not w.retired for w in self.workers)

    def retired(self) -> tuple[int, ...]:
        return tuple(i for i, w in enumerate(self.workers) if w.retired)

    def restarts(self) -> list[int]:
        return [w.restarts for w in self.workers]

    def take_events(self) -> list[str]:
        out, self.events = self.events, []
        return out

    def _retire(self, i: int, reason: str) -> None:
        """Retires worker ``i`` and gives what it did not spend of its share to the live workers."""
        w = self.workers[i]
        w.retired, w.error = True, reason
        unspent, w.share = max(w.share - w.env_steps, 0), w.env_steps
        live = [x for x in self.workers if not x.retired]
        for x, extra in zip(live, split(unspent, len(live)) if live else []):
            x.share += extra
        self.events.append(f"worker {i} {reason}" + (f"; its {unspent:,} unspent env steps go to the "
                                                     f"{len(live)} live worker(s)" if live and unspent else ""))
