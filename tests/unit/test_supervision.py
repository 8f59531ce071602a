"""The supervisor: counters across incarnations, restarts asked once, retirement, and a budget that adds up."""

from __future__ import annotations

import pytest

from a2cper_dist.runtime.supervision import Supervisor, split
from a2cper_dist.runtime.types import EpisodeStats


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def stats(steps: int, episodes: int = 0, rejected: int = 0, returns: list[float] | None = None) -> EpisodeStats:
    return EpisodeStats(steps, episodes, returns or [], [], 1, 10, rejected, 5.0)


def test_split_adds_up_and_differs_by_at_most_one() -> None:
    for total in (0, 1, 7, 10_000, 10_001):
        for parts in (1, 2, 3, 7):
            shares = split(total, parts)
            assert sum(shares) == total and max(shares) - min(shares) <= 1
    assert split(-5, 2) == [0, 0]


def test_every_counter_is_carried_over_three_incarnations() -> None:
    sup = Supervisor(2, 10_000, 5.0, Clock())
    # incarnation a: 100 steps, 3 episodes, 2 rejected; b: 50, 1, 4; c: 30, 2, 1 (each counts from 0)
    for inc, (steps, episodes, rejected) in zip("abc", [(100, 3, 2), (50, 1, 4), (30, 2, 1)]):
        sup.answered(0, stats(steps // 2, episodes, rejected // 2), None, True, inc)  # an earlier report
        sup.answered(0, stats(steps, episodes, rejected), None, True, inc)
        sup.stats()
    sup.answered(1, stats(7, 1, 0), None, True, "z")
    s0, s1 = sup.stats()
    assert (s0.env_steps, s0.episodes, s0.rejected) == (180, 6, 7)
    assert (s1.env_steps, s1.episodes, s1.rejected) == (7, 1, 0)
    assert sup.restarts() == [2, 0]
    # Polling again without a new answer changes nothing (no counter is added twice).
    again = sup.stats()[0]
    assert (again.env_steps, again.episodes, again.rejected) == (180, 6, 7)


def test_each_episode_is_reported_once() -> None:
    sup = Supervisor(1, 100, 5.0, Clock())
    sup.answered(0, stats(10, 1, returns=[9.0]), None, True, "a")
    assert sup.stats()[0].returns == [9.0]
    assert sup.stats()[0].returns == []


def test_a_restarted_incarnation_gets_what_its_predecessors_left() -> None:
    sup = Supervisor(2, 1_001, 5.0, Clock())
    assert [w.share for w in sup.workers] == [501, 500]
    sup.answered(0, stats(0), None, True, "a")
    sup.answered(1, stats(0), None, True, "b")
    assert sup.budgets() == [(0, 501), (1, 500)]
    for i, b in sup.budgets():
        sup.budget_sent(i, b)
    assert sup.budgets() == []
    sup.answered(0, stats(200), None, True, "a")
    assert sup.budgets() == []
    sup.answered(0, stats(0), None, True, "a2")  # restarted
    assert sup.budgets() == [(0, 301)]


def test_a_dead_loop_is_restarted_once_per_incarnation_and_named() -> None:
    sup = Supervisor(2, 1_000, 5.0, Clock())
    sup.answered(0, stats(10), "RuntimeError: sensor unplugged", False, "a")
    assert sup.to_restart([None, None]) == [0]
    sup.restart_sent(0)
    sup.answered(0, stats(10), "RuntimeError: sensor unplugged", False, "a")  # the old incarnation, still
    assert sup.to_restart([None, None]) == []
    assert sup.take_events() == ["worker 0 loop failed: RuntimeError: sensor unplugged: restarting it"]
    assert sup.errors() == ["worker 0: loop failed: RuntimeError: sensor unplugged"]
    sup.answered(0, stats(0), None, True, "b")
    assert sup.errors() == [] and sup.restarts() == [1, 0]
    assert sup.take_events() == ["worker 0 restarted (1 restart(s))"]
    # A loop that ended without an error spent its budget: nothing to restart.
    sup.answered(1, stats(500), None, False, "c")
    assert sup.to_restart([None, None]) == []


def test_a_silent_worker_is_restarted_after_unhealthy_after_s() -> None:
    clock = Clock()
    sup = Supervisor(2, 1_000, 5.0, clock)
    sup.answered(0, stats(10), None, True, "a")
    sup.answered(1, stats(10), None, True, "b")
    clock.t = 4.0
    assert sup.to_restart([1.0, None]) == [] and sup.unhealthy() == []
    clock.t = 6.5
    sup.answered(1, stats(20), None, True, "b")
    assert sup.unhealthy() == [0]
    assert sup.to_restart([1.0, None]) == [0]
    sup.restart_sent(0)
    clock.t = 20.0  # the new incarnation is slow to come up: no second kill of the same one
    assert sup.to_restart([6.5, None]) == [] and sup.alive() == 2
    clock.t = 6.5 + sup.retire_after_s + 1  # and never answers: retired, its share to worker 1
    assert sup.to_restart([6.5, None]) == [] and sup.alive() == 1
    assert "retired after 0 restart(s): not answering for" in sup.errors()[0]
    assert sup.workers[1].share == 1_000 - 10


def test_a_retired_worker_leaves_its_unspent_share_to_the_live_ones() -> None:
    clock = Clock()
    sup = Supervisor(3, 3_000, 5.0, clock)
    for i in range(3):
        sup.answered(i, stats(100 * (i + 1)), None, True, "abc"[i])
    sup.answered(0, stats(100), "ValueError: bad action", False, "a")
    sup.to_restart([None] * 3)
    sup.restart_sent(0)
    sup.failed(0, "ActorUnavailableError", dead=False)  # restarting
    assert sup.alive() == 3
    clock.t = 6.0
    sup.failed(0, "ActorDiedError", dead=True)  # its restarts are spent
    assert sup.alive() == 2 and sup.workers[0].retired
    shares = [w.share for w in sup.workers]
    assert shares[0] == 100 and sum(shares) == 3_000  # the shares still add up to the total
    assert shares[1] == 1_000 + 450 and shares[2] == 1_000 + 450
    (event,) = [e for e in sup.take_events() if "retired" in e]
    assert "retired after 0 restart(s): ActorDiedError" in event and "ValueError: bad action" in event
    assert "900 unspent env steps go to the 2 live worker(s)" in event
    assert sup.budgets() == [(1, 1_450), (2, 1_450)]
    # Unavailable for a while (a slow restart) retires nobody; for retire_after_s, it does.
    sup.failed(1, "ActorUnavailableError", dead=False)
    clock.t = 9.0
    sup.answered(1, stats(0), None, True, "b2")
    clock.t = 20.0
    sup.failed(1, "ActorUnavailableError", dead=False)
    clock.t = 20.0 + sup.retire_after_s - 1
    sup.failed(1, "ActorUnavailableError", dead=False)
    assert sup.alive() == 2
    clock.t = 20.0 + sup.retire_after_s + 1
    sup.failed(1, "ActorUnavailableError", dead=False)
    assert sup.alive() == 1 and sum(w.share for w in sup.workers) == 3_000


@pytest.mark.parametrize("lost", [1, 2])
def test_the_shares_add_up_to_the_total_whoever_is_lost(lost: int) -> None:
    clock = Clock()
    sup = Supervisor(3, 10_000, 1.0, clock)
    for i in range(3):
        sup.answered(i, stats(1_000), None, True, str(i))
    for i in range(lost):
        sup.failed(i, "ActorDiedError", dead=True)
    assert sup.alive() == 3 - lost
    assert sum(w.share for w in sup.workers) == 10_000
    assert sum(w.share for w in sup.workers if not w.retired) == 10_000 - 1_000 * lost


def test_a_retired_worker_is_to_be_killed_once_and_is_named_retired() -> None:
    sup = Supervisor(3, 3_000, 5.0, Clock())
    for i in range(3):
        sup.answered(i, stats(100), None, True, "abc"[i])
    assert sup.to_kill() == [] and sup.retired() == ()
    sup.failed(1, "ActorDiedError", dead=True)
    assert sup.to_kill() == [1] and sup.retired() == (1,)
    sup.kill_sent(1)
    assert sup.to_kill() == [] and sup.retired() == (1,)
    assert all(i != 1 for i, _ in sup.budgets())  # and it gets no budget any more
