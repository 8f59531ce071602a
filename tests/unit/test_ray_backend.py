"""RayBackend's polling and fetching against a fake ``ray`` (no cluster): what reaches the supervisor,
what is killed, and which Ray failures become one-line ``BackendError``s."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
import ray

from a2cper_dist import config
from a2cper_dist.runtime.backends import BackendError, RayBackend
from a2cper_dist.runtime.supervision import Supervisor
from a2cper_dist.runtime.types import EpisodeStats


class Ref:
    def __init__(self, value: Any = None, ready: bool = True, error: BaseException | None = None) -> None:
        self.value, self.ready, self.error = value, ready, error


class FakeRay:
    exceptions = ray.exceptions

    def __init__(self) -> None:
        self.killed: list[tuple[Any, bool]] = []

    def wait(self, refs, num_returns=1, timeout=None, fetch_local=True):
        ready = [r for r in refs if r.ready]
        return ready, [r for r in refs if not r.ready]

    def get(self, ref, timeout=None):
        if isinstance(ref, list):
            return [self.get(r) for r in ref]
        if ref.error is not None:
            raise ref.error
        return ref.value

    def kill(self, actor, no_restart=True):
        self.killed.append((actor, no_restart))


class Method:
    def __init__(self, answer=lambda *args: Ref()) -> None:
        self.calls: list[tuple] = []
        self.answer = answer

    def remote(self, *args):
        self.calls.append(args)
        return self.answer(*args)


class Actor:
    def __init__(self, **methods: Method) -> None:
        defaults = ("stats", "set_budget", "retire_worker", "newer_weights_ref", "node_id", "take_initial_weights")
        for name, method in {**{n: Method() for n in defaults}, **methods}.items():
            setattr(self, name, method)


def stats(steps: int) -> EpisodeStats:
    return EpisodeStats(steps, 0, [], [], 1, 10, 0, 5.0)


class Clock:
    def __init__(self) -> None:
        self.t = time.monotonic()

    def __call__(self) -> float:
        return self.t


def backend(workers: list[Actor], learner: Actor | None = None, clock: Clock | None = None) -> RayBackend:
    b = RayBackend.__new__(RayBackend)  # the wiring without a cluster: what _poll_workers and the getters use
    b.ray, b.cfg = FakeRay(), config.load(None, [])
    b.supervisor = Supervisor(len(workers), 1_000, 5.0, clock or time.monotonic)
    b.workers, b.learner, b.replays = workers, learner or Actor(), [Actor()]
    b.shells, b.groups = workers, [[i] for i in range(len(workers))]
    b.shell_of, b.slots = list(range(len(workers))), [0] * len(workers)
    b._stats_refs, b._stats_sent = [None] * len(workers), [None] * len(workers)
    b._unhealthy_s, b._weights, b._start_env_steps = 5.0, None, 0
    return b


def test_a_reply_that_arrived_is_read_even_when_the_call_is_older_than_unhealthy_after_s() -> None:
    """After a long driver pause (an evaluation), the answer is there: it must count, not be asked again."""
    w = Actor(stats=Method(lambda slot: Ref((stats(123), None, True, "inc-a"))))
    b = backend([w])
    b._stats_refs[0], b._stats_sent[0] = w.stats.remote(0), time.monotonic() - 100.0
    w.stats.calls.clear()
    b._poll_workers()
    assert b.supervisor.workers[0].raw.env_steps == 123 and b.supervisor.workers[0].incarnation == "inc-a"
    assert w.stats.calls == [] and b.ray.killed == []  # not asked again, not restarted


def test_a_call_that_has_not_answered_for_unhealthy_after_s_is_asked_again() -> None:
    w = Actor(stats=Method(lambda slot: Ref(ready=False)))
    b = backend([w])
    first_sent = time.monotonic() - 100.0
    b._stats_refs[0], b._stats_sent[0] = Ref(ready=False), first_sent
    b._poll_workers()
    assert len(w.stats.calls) == 1 and b._stats_sent[0] == first_sent  # silence is measured from the first


def test_a_retired_worker_is_killed_for_good_once_and_the_replay_drops_its_pushes() -> None:
    workers = [Actor(stats=Method(lambda slot: Ref(ready=False))) for _ in range(2)]
    clock = Clock()
    b = backend(workers, clock=clock)
    b.supervisor.failed(0, "ActorUnavailableError", dead=False)  # its node is cut off ...
    clock.t += b.supervisor.retire_after_s + 1
    b.supervisor.failed(0, "ActorUnavailableError", dead=False)  # ... for longer than retire_after_s
    b.supervisor.answered(1, stats(0), None, True, "b")  # worker 1 is fine
    assert b.supervisor.alive() == 1
    b._poll_workers()
    assert b.ray.killed == [(workers[0], True)] and b.replays[0].retire_worker.calls == [(0,)]
    b._poll_workers()
    assert b.ray.killed == [(workers[0], True)]  # once
    assert len(workers[0].stats.calls) == 0 and len(workers[1].stats.calls) == 1  # nobody asks it any more


def test_a_retired_worker_is_left_out_of_the_policy_lag() -> None:
    from a2cper_dist.runtime.backends import RunStatus
    from a2cper_dist.runtime.progress import policy_lag

    workers = [EpisodeStats(100, 0, [], [], v, u) for v, u in [(1, 10), (200, 2_000), (198, 1_980)]]
    snap = RunStatus(workers, {"updates": 2_010}, {}, [], 2, [0, 0, 0], [], [], retired=(0,))
    assert policy_lag(snap) == pytest.approx(20.0)  # (10 + 30) / 2; with the frozen worker 0 it was 680
    assert policy_lag(snap._replace(retired=())) == pytest.approx((2_000 + 10 + 30) / 3)


@pytest.mark.parametrize("error", [ray.exceptions.GetTimeoutError("timed out"),
                                   ray.exceptions.RayActorError()])
def test_ray_failures_in_the_getters_are_one_line_backend_errors(error: BaseException) -> None:
    learner = Actor(newer_weights_ref=Method(lambda have: Ref(error=error)), node_id=Method(lambda: Ref(error=error)))
    b = backend([Actor(node_id=Method(lambda: Ref("node")))], learner)
    with pytest.raises(BackendError, match="cannot fetch the learner's weights"):
        b.latest_weights()
    with pytest.raises(BackendError, match="cannot ask the actors where they run"):
        b.placement()
    with pytest.raises(BackendError, match="cannot ask the actors where they run"):
        b.describe()


def test_a_new_incarnation_s_budget_carries_the_run_s_env_steps() -> None:
    """A re-created worker starts its schedules (DQN's epsilon) from the run's env steps, not its segment's start."""
    workers = [Actor(stats=Method(lambda slot: Ref((stats(300), None, True, "a")))),
               Actor(stats=Method(lambda slot: Ref((stats(200), None, True, "b"))))]
    b = backend(workers)
    b._start_env_steps = 10_000  # a resumed segment
    b._poll_workers()
    assert workers[0].set_budget.calls == [(500, 10_500, 0)] and workers[1].set_budget.calls == [(500, 10_500, 0)]
    workers[0].stats = Method(lambda slot: Ref((stats(0), None, True, "a2")))  # Ray re-created worker 0
    b._poll_workers()
    b._poll_workers()
    assert workers[0].set_budget.calls[-1] == (200, 10_500, 0)  # what it left of its share; the run's steps so far


def started(monkeypatch: pytest.MonkeyPatch, free: dict[str, float], never_ready: str,
            embedded: bool = False) -> tuple[list, FakeRay]:
    """RayBackend's start-up against fake actor classes: ``never_ready`` ("learner") does not answer its first
    ``ready``; the cluster has ``free``; ``embedded``: the Ray is the run's own (``embedded.claim``), else one it
    joined. Returns every actor made, in order, and the fake Ray."""
    from a2cper_dist.runtime import actors, backends

    made: list[Actor] = []

    class Cls:
        def __init__(self, kind: str) -> None:
            self.kind = kind

        def options(self, **kwargs: Any) -> Cls:
            self.kwargs = kwargs
            return self

        def remote(self, *args: Any) -> Actor:
            actor = Actor()
            actor.options, actor.args = getattr(self, "kwargs", {}), args
            self.kwargs = {}
            first = self.kind == never_ready and not any(a.kind == self.kind for a in made)
            actor.kind, actor.ready = self.kind, Method(lambda: Ref(True, ready=not first))
            made.append(actor)
            return actor

    fake = FakeRay()

    def get(ref, timeout=None):
        if isinstance(ref, list) and not all(r.ready for r in ref):
            raise ray.exceptions.GetTimeoutError()
        return FakeRay.get(fake, ref)

    monkeypatch.setattr(actors, "remote_classes", lambda cfg: (Cls("replay"), Cls("learner"), Cls("worker")))
    monkeypatch.setattr(backends.embedded, "claim", lambda: embedded)
    for name, fn in (("is_initialized", lambda: True), ("get", get), ("wait", fake.wait), ("kill", fake.kill),
                     ("put", lambda value: Ref(value)),
                     ("available_resources", lambda: free), ("cluster_resources", lambda: free)):
        monkeypatch.setattr(ray, name, fn)
    monkeypatch.setattr(ray.util, "get_current_placement_group", lambda: None)
    return made, fake


def test_actors_that_do_not_start_while_the_cluster_has_room_are_started_once_more(monkeypatch, capsys) -> None:
    from a2cper_dist.runtime.envs import check_env

    made, fake = started(monkeypatch, {"CPU": 4.0}, never_ready="learner")
    b = RayBackend(config.load(None, ["worker.num_workers=2"]), check_env("CartPole-v1"), "x:1", "127.0.0.2")
    assert [a.kind for a in made] == ["replay", "learner", "worker", "worker"] * 2
    assert [a for a, _ in fake.killed] == made[:4]  # the first set, all of it, for good
    assert b.learner is made[5] and b.replays == [made[4]] and b.workers == made[6:]
    assert "(learner)" in capsys.readouterr().out


def test_on_its_own_ray_a_run_creates_the_workers_first_and_on_a_cluster_the_replay_and_learner(monkeypatch) -> None:
    """On the embedded Ray (sized for every actor) the shells go first, to take the worker processes Ray started
    with it; on a joined cluster the replay and the learner go first, so that the resources meant for them (the
    compose stack's head) are theirs before the workers spread."""
    from a2cper_dist.runtime.envs import check_env

    cfg = config.load(None, ["worker.num_workers=2"])
    made, _ = started(monkeypatch, {"CPU": 4.0}, never_ready="none", embedded=True)
    b = RayBackend(cfg, check_env("CartPole-v1"), None, "127.0.0.2")
    assert [a.kind for a in made] == ["worker", "worker", "replay", "learner"]
    assert b.replays == [made[2]] and b.learner is made[3] and b.workers == made[:2]
    made, _ = started(monkeypatch, {"CPU": 4.0}, never_ready="none", embedded=False)
    RayBackend(cfg, check_env("CartPole-v1"), "x:1", "127.0.0.2")
    assert [a.kind for a in made] == ["replay", "learner", "worker", "worker"]


def test_replay_shards_are_actors_of_their_own_spread_over_the_nodes_and_the_learner_gets_them_all(
        monkeypatch) -> None:
    from a2cper_dist.runtime.envs import check_env

    cfg = config.load(None, ["worker.num_workers=4", "replay.shards=2", "replay.capacity=1000", "replay.min_size=200"])
    made, _ = started(monkeypatch, {"CPU": 4.0}, never_ready="none", embedded=False)
    b = RayBackend(cfg, check_env("CartPole-v1"), "x:1", "127.0.0.2")
    assert [a.kind for a in made] == ["replay", "replay", "learner", *["worker"] * 4]
    assert b.replays == made[:2] and all(r.options["scheduling_strategy"] == "SPREAD" for r in b.replays)
    assert [r.args[0].replay.capacity for r in b.replays] == [500, 500]  # each its share
    assert made[2].args[3] == b.replays  # the learner samples from both
    assert made[3].args[2] == [r.options["name"] for r in b.replays]  # each shell finds them by name
    one = config.load(None, ["worker.num_workers=2"])
    made, _ = started(monkeypatch, {"CPU": 4.0}, never_ready="none", embedded=False)
    RayBackend(one, check_env("CartPole-v1"), "x:1", "127.0.0.2")
    assert made[0].options["scheduling_strategy"] is None  # one replay: placed as before


def test_a_fresh_run_hands_every_shell_the_learners_initial_weights_once(monkeypatch) -> None:
    from a2cper_dist.runtime.envs import check_env

    made, _ = started(monkeypatch, {"CPU": 4.0}, never_ready="none")
    cfg = config.load(None, ["worker.num_workers=3", "worker.workers_per_process=2"])
    RayBackend(cfg, check_env("CartPole-v1"), "x:1", "127.0.0.2")
    shells = [a for a in made if a.kind == "worker"]
    assert len(shells) == 2
    refs = [call for s in shells for call in s.take_initial_weights.calls]
    assert len(refs) == 2 and refs[0] == refs[1]  # one put, one call per shell
    assert refs[0][0].value.version == 0 and refs[0][0].value.acting


def test_the_long_poll_acts_with_offered_weights_until_the_learner_s_come(monkeypatch) -> None:
    """``LongPollFeed.offer``: a shell's workers take the driver's initial weights while the learner has not answered;
    the learner's first publication replaces them, and an offer after it is ignored."""
    import threading

    from a2cper_dist.runtime import actors
    from a2cper_dist.runtime.types import Weights

    answer = threading.Event()
    first = Weights(1, 0, {"w": np.ones(1)})

    def get(call, timeout=None):  # the learner's long-poll: no answer until ``answer`` is set
        if not answer.wait(timeout=min(timeout or 5.0, 5.0)):
            raise ray.exceptions.GetTimeoutError()
        return [first] if call[0] < 1 else None

    monkeypatch.setattr(actors.ray, "get", get)
    stop = threading.Event()
    feed = actors.LongPollFeed(Actor(wait_newer_weights_ref=Method(lambda have: (have,))), stop)
    try:
        assert feed.first(0.05) is None
        initial = Weights(0, 0, {"w": np.zeros(1)})
        feed.offer(initial)
        assert feed.first(0.0) is initial and feed.newer(-1) is initial
        answer.set()
        deadline = time.monotonic() + 5
        while feed.newer(0) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert feed.newer(0) is first
        feed.offer(initial)
        assert feed.newer(-1) is first
    finally:
        stop.set()
        answer.set()


def test_actors_the_cluster_has_no_room_for_are_not_started_again(monkeypatch) -> None:
    from a2cper_dist.runtime.envs import check_env

    made, fake = started(monkeypatch, {"CPU": 0.5}, never_ready="learner")
    with pytest.raises(BackendError, match=r"not running after 180 s \(learner\).*available: \{'CPU': 0.5\}"):
        RayBackend(config.load(None, ["worker.num_workers=2"]), check_env("CartPole-v1"), "x:1", "127.0.0.2")
    assert len(made) == 4 and [a for a, _ in fake.killed] == made


def shared(n: int, per_process: int, clock: Clock | None = None, answer: Any = None) -> tuple[RayBackend, list[Actor]]:
    """A backend whose ``n`` workers share shells of ``per_process`` (``worker.workers_per_process``); each shell's
    stats calls answer ``answer(slot)``."""
    from a2cper_dist.runtime.backends import shell_groups

    groups = shell_groups(n, per_process)
    shells = [Actor(stats=Method(answer)) for _ in groups]
    for s in shells:
        s.retire = Method()
    b = backend([shells[i // per_process] for i in range(n)], clock=clock)
    b.shells, b.groups = shells, groups
    b.shell_of, b.slots = [i // per_process for i in range(n)], [i % per_process for i in range(n)]
    return b, shells


def test_shell_groups_hold_consecutive_workers_and_the_last_one_the_rest() -> None:
    from a2cper_dist.runtime.backends import shell_groups

    assert shell_groups(5, 2) == [[0, 1], [2, 3], [4]] and shell_groups(3, 1) == [[0], [1], [2]]
    assert shell_groups(2, 4) == [[0, 1]]


def test_each_worker_of_a_shared_shell_is_asked_for_its_own_slot() -> None:
    b, shells = shared(4, 2, answer=lambda slot: Ref((stats(10 * (slot + 1)), None, True, "inc")))
    b._poll_workers()
    assert [len(s.stats.calls) for s in shells] == [2, 2] and shells[0].stats.calls == [(0,), (1,)]
    assert [w.raw.env_steps for w in b.supervisor.workers] == [10, 20, 10, 20]
    assert sorted(shells[1].set_budget.calls) == [(250, 60, 0), (250, 60, 1)]  # each slot's own share


def test_one_restart_of_a_shared_shell_restarts_its_workers_once() -> None:
    """A hung process restarts as a whole, so both of its workers restart: killed once, and their silence while
    the process comes back asks no second restart."""
    clock = Clock()
    b, shells = shared(2, 2, clock, lambda slot: Ref((stats(5), None, True, "a")))
    b._poll_workers()
    shells[0].stats = Method(lambda slot: Ref(ready=False))  # hung
    clock.t += b.supervisor.unhealthy_after_s + 1
    b._poll_workers()
    assert b.ray.killed == [(shells[0], False)]
    assert all(w.restarted_from == "a" for w in b.supervisor.workers)
    shells[0].stats = Method(lambda slot: Ref(ready=False))  # the process is coming back
    clock.t += b.supervisor.unhealthy_after_s + 1
    b._poll_workers()
    clock.t += b.supervisor.unhealthy_after_s + 1
    b._poll_workers()
    assert b.ray.killed == [(shells[0], False)]


def failing_first(restart: Ref) -> tuple[RayBackend, list[Actor]]:
    """Two workers in one shell, worker 0's loop failed (the process answers); the shell's restart answers
    ``restart``."""
    answers = {0: (stats(5), "ValueError: boom", False, "a"), 1: (stats(5), None, True, "a")}
    b, shells = shared(2, 2, Clock(), lambda slot: Ref(answers[slot]))
    shells[0].restart = Method(lambda slot: restart)
    return b, shells


def test_a_failed_loop_in_a_shared_shell_restarts_alone_and_its_sibling_goes_on() -> None:
    b, shells = failing_first(Ref(True))
    b._poll_workers()
    assert shells[0].restart.calls == [(0,)] and b.ray.killed == []
    shells[0].stats = Method(lambda slot: Ref((stats(0), None, True, "a-1" if slot == 0 else "a")))
    b._poll_workers()
    assert b.supervisor.restarts() == [1, 0]
    assert (495, 5, 0) in shells[0].set_budget.calls  # the new loop's budget: its share of 500 less the 5 steps taken


@pytest.mark.parametrize("answer, killed, retired", [
    (Ref(False), [], (0,)),  # its own restarts spent: retired, the process and its sibling go on
    (Ref(error=RuntimeError("the env would not build")), "the process", ()),  # the process restarts instead
])
def test_a_failed_loop_whose_shell_cannot_restart_it(answer: Ref, killed: Any, retired: tuple) -> None:
    b, shells = failing_first(answer)
    b._poll_workers()
    assert b.ray.killed == ([(shells[0], False)] if killed == "the process" else killed)
    assert b.supervisor.retired() == retired
    assert shells[0].retire.calls == [(0,) for _ in retired] and b.supervisor.alive() == 2 - len(retired)


def test_a_retired_worker_of_a_shared_shell_stops_alone_until_its_shell_has_no_live_worker() -> None:
    clock = Clock()
    b, shells = shared(4, 2, clock, lambda slot: Ref(ready=False))
    sup = b.supervisor
    sup.failed(1, "ActorUnavailableError", dead=False)
    clock.t += sup.retire_after_s + 1
    sup.failed(1, "ActorUnavailableError", dead=False)
    for j in (0, 2, 3):
        sup.answered(j, stats(0), None, True, "a")  # the others are fine
    b._poll_workers()
    assert shells[0].retire.calls == [(1,)] and b.ray.killed == [] and b.replays[0].retire_worker.calls == [(1,)]
    sup.failed(0, "ActorDiedError", dead=True)
    b._poll_workers()
    assert b.ray.killed == [(shells[0], True)] and shells[0].retire.calls == [(1,)]
    assert b.replays[0].retire_worker.calls == [(1,), (0,)] and shells[1].retire.calls == []


def test_many_more_worker_processes_than_cpus_get_a_hint_to_share_them() -> None:
    from a2cper_dist.runtime.backends import shared_process_hint

    hint = shared_process_hint(16, 1, 2.0)
    assert hint is not None and "16 env workers in 16 processes on 2 CPUs" in hint and "--workers-per-process 8" in hint
    assert shared_process_hint(8, 1, 2.0) is None and shared_process_hint(16, 8, 2.0) is None
    assert shared_process_hint(64, 1, 32.0) is None and shared_process_hint(2, 1, 0.0) is None
