"""Two ways to run the same wiring: Ray actors, or everything in this process.

The driver sees only this interface: ``advance`` lets training progress for a
moment, ``poll`` returns counters, ``latest_weights`` the newest actor.
"""

from __future__ import annotations

import time
import uuid
from typing import Any, NamedTuple

from a2cper_dist.config import Config
from a2cper_dist.persist.learner_codec import load_learner, save_learner
from a2cper_dist.replay import shards, store
from a2cper_dist.runtime import embedded
from a2cper_dist.runtime.embedded import startup_concurrency  # noqa: F401  (its callers import it from here)
from a2cper_dist.runtime.envs import EnvInfo
from a2cper_dist.runtime.learner import Learner
from a2cper_dist.runtime.loops import (
    LearnerLoop,
    LocalTransport,
    WeightsBoard,
    WorkerLoop,
    adopts_at_episode_end,
    local_replay,
)
from a2cper_dist.runtime.supervision import Supervisor, split
from a2cper_dist.runtime.types import EpisodeStats, Weights
from a2cper_dist.runtime.worker import EnvWorker

POLL_INTERVAL_S = 0.25
STARTUP_TIMEOUT_S = 180.0
WORKER_STATS_WAIT_S = 1.0
WORKER_RESTART_WAIT_S = 30.0
"""How long the driver waits for a shared process to restart one worker's failed loop (its new envs built) before
it restarts the whole process instead."""
STOP_GRACE_S = 3.0
"""How long ``stop`` lets the workers' and the learner's loops end before it kills the actors (a loop sees its
stop within ``actors.WAIT_SLICE_S``, or once its current update or step is done)."""
STOP_WAIT_S = 10.0


class RunStatus(NamedTuple):
    """What ``Backend.poll`` returns: the run's counters and the workers' health at one poll."""

    workers: list[EpisodeStats]
    """Each worker's counters over all its incarnations, and the episodes it finished since the previous poll."""
    learner: dict[str, Any]
    replay: dict[str, Any]
    worker_errors: list[str]
    workers_alive: int
    """Workers not dead (a worker that spent its share of the budget is alive)."""
    restarts: list[int]
    unhealthy: list[int]
    """Indices of workers that have not answered for ``worker.unhealthy_after_s``."""
    events: list[str]
    """What happened to the workers since the previous poll (restarts, failed loops, retirements), one line each."""
    retired: tuple[int, ...] = ()
    """Indices of retired workers: their actors are killed, and their frozen weights count in no policy lag."""


class BackendError(RuntimeError):
    """An actor failed in a way the run cannot continue from."""


class Resume(NamedTuple):
    """What a backend restores from: the checkpoint's learner and replay bytes, and how far the run got."""

    learner: bytes
    replay: bytes
    env_steps: int
    resumes: int


def fits(demand: dict[str, float], free: dict[str, float]) -> bool:
    """Whether the cluster's free resources cover ``demand`` (summed over nodes: a necessary condition only)."""
    return all(free.get(key, 0.0) >= value for key, value in demand.items() if value > 0)


def shell_groups(num_workers: int, per_process: int) -> list[list[int]]:
    """The worker indices each env-worker shell hosts: ``per_process`` consecutive ones (the last shell fewer)."""
    return [list(range(first, min(first + per_process, num_workers))) for first in range(0, num_workers, per_process)]


def replay_labels(shards: int) -> list[str]:
    """The replay actors' labels in messages: ``replay``, or ``replay 0`` ... with several shards."""
    return ["replay"] if shards == 1 else [f"replay {s}" for s in range(shards)]


def shell_name(indices: list[int]) -> str:
    return f"worker {indices[0]}" if len(indices) == 1 else f"workers {indices[0]}-{indices[-1]}"


def shared_process_hint(num_workers: int, per_process: int, cpus: float) -> str | None:
    """A line for a run with many more worker processes than the cluster's CPUs (None otherwise): each process
    costs CPU of its own, and sharing processes is what lets the workers scale there."""
    processes = -(-num_workers // per_process)
    if cpus <= 0 or processes <= 4 * cpus:
        return None
    suggest = max(2, -(-num_workers // max(int(cpus), 1)))
    return (f"{num_workers} env workers in {processes} processes on {cpus:g} CPUs: each Ray process costs CPU of its "
            f"own; --workers-per-process {suggest} (worker.workers_per_process) shares them (docs/scaling.md)")


def segment(resume: Resume | None) -> int:
    """Which segment of the run this is (0, then one more each resume): its envs get other seeds."""
    return 0 if resume is None else resume.resumes


class InProcessBackend:
    """Workers, replay and learner as plain objects in this process, running the actors' own loops
    (``loops.WorkerLoop``, ``loops.LearnerLoop``) through direct calls (``loops.LocalTransport``)."""

    def __init__(self, cfg: Config, info: EnvInfo, resume: Resume | None = None) -> None:
        self.cfg = cfg
        dim = info.encoder.dim
        start = resume.env_steps if resume else 0
        self.workers = [EnvWorker(cfg, i, segment(resume), start) for i in range(cfg.worker.num_workers)]
        self.learner = Learner(cfg, dim, info.num_actions)
        if resume is None:
            self.replays = store.make_stores(cfg, dim, info.num_actions)
        else:
            self.replays = store.stores_from_bytes(resume.replay, cfg, dim, info.num_actions,
                                                   source="checkpoint replay.msgpack")
            load_learner(self.learner, resume.learner, source="checkpoint learner.pt")
        self.replay = self.replays[0]
        """The first shard: the replay itself unless ``replay.shards`` > 1."""
        self.budgets = split(cfg.run.total_env_steps - (resume.env_steps if resume else 0), cfg.worker.num_workers)
        self.started = time.perf_counter()
        transport, lr = LocalTransport(), cfg.learner
        replays = [local_replay(r) for r in self.replays]
        self.board = WeightsBoard()
        self.board.publish(self.learner.publish())
        n = len(replays)
        self.worker_loops = [WorkerLoop(w, replays[shards.shard_of(w.index, n)], self.board, transport,
                                        cfg.worker.max_pushes_in_flight, budget,
                                        at_episode_end=adopts_at_episode_end(cfg))
                             for w, budget in zip(self.workers, self.budgets)]
        self.learner_loop = LearnerLoop(self.learner, replays, transport, lr.batches_per_call, lr.prefetch,
                                        self.board.publish)
        for loop in self.worker_loops:
            loop.start()

    def advance(self, until_env_steps: int | None = None) -> None:
        """Step and train for up to a poll interval; return early once the workers' steps reach
        ``until_env_steps`` (the next evaluation), so evaluations fall at the same point of the
        same run whatever the machine's speed: a fixed seed then gives the same curve."""
        end = time.perf_counter() + POLL_INTERVAL_S
        while time.perf_counter() < end:
            progressed = False
            for loop in self.worker_loops:
                progressed = loop.step() or progressed
            try:
                while self.learner_loop.step():
                    progressed = True
            except Exception as exc:  # as the Ray learner reports it: the run cannot go on without it
                raise BackendError(f"learner failed: {type(exc).__name__}: {exc}") from exc
            if not progressed:
                return
            if until_env_steps is not None and sum(w.env_steps for w in self.workers) >= until_env_steps:
                return

    def poll(self) -> RunStatus:
        learner = {**self.learner.stats(), "wall_seconds": time.perf_counter() - self.started}
        n = len(self.workers)
        replay = shards.merge_stats([r.stats() for r in self.replays])
        return RunStatus([w.stats() for w in self.workers], learner, replay, [], n, [0] * n, [], [])

    def latest_weights(self) -> Weights:
        return self.board.ref

    def checkpoint(self) -> tuple[bytes, bytes]:
        """(learner bytes, replay bytes), taken between two updates, the replay with every priority sent."""
        self.learner_loop.flush()
        return save_learner(self.learner), store.stores_to_bytes([store.to_bytes(r) for r in self.replays])

    def describe(self) -> str:
        return "in-process (no Ray)"

    def placement(self) -> dict[str, Any]:
        return {"learner": "local", "replay": "local", "workers": ["local"] * len(self.workers)}

    def stop(self) -> None:
        for w in self.workers:
            w.close()


class RayBackend:
    """Replay, learner and env workers as Ray actors; the driver stays out of the data path."""

    def __init__(self, cfg: Config, info: EnvInfo, address: str | None, node_ip: str,
                 resume: Resume | None = None) -> None:
        import ray

        from a2cper_dist.runtime.actors import remote_classes
        from a2cper_dist.runtime.learner import initial_weights

        self.ray = ray
        self.cfg = cfg
        claimed = embedded.claim()
        self.owns_ray = claimed or not ray.is_initialized()
        self.own_node = claimed or (not ray.is_initialized() and address is None)
        """The run's own embedded Ray: one node, sized for every actor (``_start_actors`` starts the workers first)."""
        if ray.is_initialized():
            pass  # started early by launch (ours), or a caller (a test, a notebook) connected this process
        elif address is None:
            embedded.start(cfg, node_ip)
            embedded.claim()
        else:
            ray.init(address=address, logging_level="warning",  # type: ignore[arg-type]  # Ray's stub: int only
                     log_to_driver=True)
        self._classes = remote_classes(cfg)
        start = resume.env_steps if resume else 0
        n = cfg.worker.num_workers
        hint = shared_process_hint(n, cfg.worker.workers_per_process, ray.cluster_resources().get("CPU", 0.0))
        if hint:
            print(f"a2cper_dist: {hint}", flush=True)
        self.supervisor = Supervisor(n, cfg.run.total_env_steps - start, cfg.worker.unhealthy_after_s)
        self._initial = None if resume else ray.put(initial_weights(cfg, info.encoder.dim, info.num_actions))
        """A fresh run's workers act with these until the learner's first weights come (``learner.initial_weights``):
        they need not wait for the learner's process to start. A resumed run's workers wait for the learner's."""
        for attempt in (1, 2):
            actors = self._start_actors(info, resume, start)
            late, free = self._wait_ready(actors)
            if not late:
                break
            self._kill_all(actors)  # the ones that did start hold resources that a retry will need
            need = self.cfg.resources
            message = (f"actors not running after {STARTUP_TIMEOUT_S:.0f} s ({', '.join(late)}); the cluster may lack "
                       f"resources (learner {need.learner_cpus} CPU {dict(need.learner_resources) or ''}, "
                       f"{self.cfg.replay.shards} replay x {need.replay_cpus} CPU {dict(need.replay_resources) or ''}, "
                       f"{n} workers x {need.worker_cpus} CPU); available: {free}")
            if attempt == 2 or not fits(self._demands(late), free):
                raise BackendError(message)
            # The cluster had room: in the compose test a resumed learner's lease waited for ever on its argument
            # (its checkpoint bytes, pulled from the driver's node; docs/operations.md). New actors put theirs anew.
            print(f"a2cper_dist: {message}; the cluster has room for them: starting them once more", flush=True)
        self._weights: Weights | None = None
        self._stats_refs: list[Any] = [None] * n
        self._stats_sent: list[float | None] = [None] * n
        self._unhealthy_s = cfg.worker.unhealthy_after_s
        self._start_env_steps = start

    def _start_actors(self, info: EnvInfo, resume: Resume | None, start: int) -> list[Any]:
        """Creates the replay, the learner and the env workers (under new names); returns them in that order.

        On a cluster the replay and the learner are created first, so that they get the resources meant for them
        (the compose stack's head) before the workers spread. On the run's own embedded Ray, sized for every
        actor, the workers go first: Ray leases its worker processes in that order, so they take the ones it
        started with ``ray.init`` and step while the learner's process imports torch. The shells look the other
        two up by name (``actors.named_actor``, which waits for a name not yet registered)."""
        ray, cfg = self.ray, self.cfg
        Replay, Learner_, Worker = self._classes
        dim = info.encoder.dim
        run_id = uuid.uuid4().hex[:12]
        learner_name = f"a2cper-learner-{run_id}"
        replay_ids = [f"a2cper-replay-{run_id}-{s}" for s in range(cfg.replay.shards)]
        states = store.shard_bytes(resume.replay, cfg, "checkpoint replay.msgpack") if resume else \
            [None] * cfg.replay.shards
        # Inside a placement group (a tune trial's) the workers stay in it; SPREAD would take them out.
        spread = "SPREAD" if ray.util.get_current_placement_group() is None else None
        self.groups = shell_groups(cfg.worker.num_workers, cfg.worker.workers_per_process)
        shares = [w.share for w in self.supervisor.workers]

        def central() -> None:
            # Several shards spread over the nodes as the workers do (their point is CPU on more than one node).
            where = spread if cfg.replay.shards > 1 else None
            self.replays = [Replay.options(name=name, scheduling_strategy=where)
                            .remote(shards.shard_config(cfg, s), dim, info.num_actions, state)
                            for s, (name, state) in enumerate(zip(replay_ids, states))]
            self.learner = Learner_.options(name=learner_name).remote(cfg, dim, info.num_actions, self.replays,
                                                                      resume.learner if resume else None)

        def shells() -> None:
            self.shells = [Worker.options(scheduling_strategy=spread, num_cpus=cfg.resources.worker_cpus * len(idx))
                           .remote(cfg, idx, replay_ids, learner_name, [shares[i] for i in idx], segment(resume),
                                   start)
                           for idx in self.groups]

        for make in (shells, central) if self.own_node else (central, shells):
            make()
        if self._initial is not None:
            for shell in self.shells:  # runs once the shell's __init__ has returned: its loops wait for weights then
                shell.take_initial_weights.remote(self._initial)
        self.shell_of = [g for g, idx in enumerate(self.groups) for _ in idx]
        """Worker index -> its shell's place in ``shells``."""
        self.slots = [slot for idx in self.groups for slot in range(len(idx))]
        """Worker index -> its place in its shell."""
        self.workers = [self.shells[g] for g in self.shell_of]
        """Worker index -> its shell's handle (several indices share one with ``worker.workers_per_process`` > 1)."""
        return [*self.replays, self.learner, *self.shells]

    def _demands(self, late: list[str]) -> dict[str, float]:
        """What the late actors ask of the cluster, summed by resource."""
        res = self.cfg.resources
        total: dict[str, float] = {}
        hosted = {shell_name(idx): len(idx) for idx in self.groups}
        for name in late:
            if name.startswith("replay"):
                ask = {"CPU": res.replay_cpus, **res.replay_resources}
            elif name == "learner":
                ask = {"CPU": res.learner_cpus, **res.learner_resources}
            else:
                ask = {"CPU": res.worker_cpus * hosted.get(name, 1)}
            for key, value in ask.items():
                total[key] = total.get(key, 0.0) + value
        return total

    def _wait_ready(self, actors: list[Any]) -> tuple[list[str], dict[str, float]]:
        """The actors not running after STARTUP_TIMEOUT_S (by name) and the cluster's free resources then."""
        ray = self.ray
        refs = [a.ready.remote() for a in actors]
        try:
            ray.get(refs, timeout=STARTUP_TIMEOUT_S)
            return [], {}
        except ray.exceptions.GetTimeoutError:
            _, waiting = ray.wait(refs, num_returns=len(refs), timeout=1, fetch_local=False)
            names = [*replay_labels(len(self.replays)), "learner", *(shell_name(idx) for idx in self.groups)]
            # read before the kills give the started actors' resources back
            return [name for name, ref in zip(names, refs) if ref in waiting], ray.available_resources()
        except ray.exceptions.RayActorError as exc:
            self._kill_all(actors)
            raise BackendError(f"an actor failed to start: {exc}") from None

    def _kill_all(self, actors: list[Any]) -> None:
        """Kills each actor for good (no restart); one that is already dead or unreachable stops no other."""
        for actor in actors:
            try:
                self.ray.kill(actor, no_restart=True)
            except Exception:  # already dead, or its node is gone: nothing left to kill
                pass

    def advance(self, until_env_steps: int | None = None) -> None:
        time.sleep(POLL_INTERVAL_S)

    def poll(self) -> RunStatus:
        ray = self.ray
        learner_ref, replay_refs = self.learner.stats.remote(), [r.stats.remote() for r in self.replays]
        try:
            learner = ray.get(learner_ref, timeout=30)
            replay = shards.merge_stats(ray.get(replay_refs, timeout=30))
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError) as exc:
            raise BackendError(f"learner or replay actor failed: {exc}") from None
        if learner.get("error"):
            raise BackendError(f"learner failed: {learner['error']}")
        self._poll_workers()
        sup = self.supervisor
        return RunStatus(sup.stats(), learner, replay, sup.errors(), sup.alive(), sup.restarts(), sup.unhealthy(),
                         sup.take_events(), sup.retired())

    def _poll_workers(self) -> None:
        """One stats call in flight per worker, then what the supervisor asks: restarts and budgets."""
        ray, sup = self.ray, self.supervisor
        now = time.monotonic()
        for i, w in enumerate(self.workers):
            sent, ref = self._stats_sent[i], self._stats_refs[i]
            if ref is not None and sent is not None and now - sent > self._unhealthy_s and \
                    not ray.wait([ref], timeout=0)[0]:
                # A call into a node that vanished without closing its connections (a killed
                # container, a partition) may never return: ask again; the handle sends the new
                # call to the actor's current incarnation, so a restart is still noticed. A reply
                # that did arrive (the driver was busy: an evaluation, a checkpoint) is read below.
                self._stats_refs[i] = None
            if self._stats_refs[i] is None and not sup.workers[i].retired:
                self._stats_refs[i] = w.stats.remote(self.slots[i])
                if sent is None:  # a call asked again keeps the time of the first: silence is measured from it
                    self._stats_sent[i] = now
        pending = [r for r in self._stats_refs if r is not None]
        if pending:
            ray.wait(pending, num_returns=len(pending), timeout=WORKER_STATS_WAIT_S)
        for i, ref in enumerate(self._stats_refs):
            if ref is None or not ray.wait([ref], timeout=0)[0]:
                continue
            self._stats_refs[i], self._stats_sent[i] = None, None
            try:
                s, err, loop_alive, incarnation = ray.get(ref)
            except ray.exceptions.RayActorError as exc:
                # Dead for good (its restarts spent), or unavailable while Ray re-creates it.
                sup.failed(i, type(exc).__name__, dead=isinstance(exc, ray.exceptions.ActorDiedError))
                continue
            sup.answered(i, s, err, loop_alive, incarnation)
        restarted: set[int] = set()
        for i in sup.to_restart(self._stats_sent):
            # A dead loop or a hung process: Ray re-creates the actor (within worker.max_restarts),
            # or, with its restarts spent, it dies and the supervisor retires it. The shell's other
            # workers restart with it: asked for too, so that their silence meanwhile asks no second one.
            # A loop that failed in a shared process that still answers is restarted alone, in its thread.
            g = self.shell_of[i]
            if g not in restarted and len(self.groups[g]) > 1 and sup.workers[i].loop_failed and \
                    self._restart_in_place(i):
                continue
            if g not in restarted:
                restarted.add(g)
                ray.kill(self.shells[g], no_restart=False)
                for j in self.groups[g]:
                    if not sup.workers[j].retired:
                        sup.restart_sent(j)
                        self._stats_refs[j], self._stats_sent[j] = None, None
        for i in sup.to_kill():
            # Retired: its share went to the live workers, so whatever it still steps is counted nowhere.
            # Its loop is stopped (its shell killed for good, no restart, once none of its workers is live),
            # and the replay drops any push of it still on its way.
            g = self.shell_of[i]
            if all(sup.workers[j].retired for j in self.groups[g]):
                self._kill_all([self.shells[g]])
            else:
                self.shells[g].retire.remote(self.slots[i])
            self.replays[shards.shard_of(i, len(self.replays))].retire_worker.remote(i)
            sup.kill_sent(i)
            self._stats_refs[i], self._stats_sent[i] = None, None
        run_env_steps = self._start_env_steps + sum(w.env_steps for w in sup.workers)
        for i, budget in sup.budgets():
            self.workers[i].set_budget.remote(budget, run_env_steps, self.slots[i])
            sup.budget_sent(i, budget)

    def _restart_in_place(self, i: int) -> bool:
        """Asks worker ``i``'s shell to restart its failed loop alone (``EnvWorkerShell.restart``); a worker whose
        own restarts are spent is retired. False where the shell could not (the process restarts instead)."""
        sup = self.supervisor
        try:
            again = self.ray.get(self.shells[self.shell_of[i]].restart.remote(self.slots[i]),
                                 timeout=WORKER_RESTART_WAIT_S)
        except Exception:  # the process died or hangs meanwhile, or the new envs failed to build: restart the process
            return False
        if again:
            sup.restart_sent(i)
        else:
            sup.failed(i, f"its restarts are spent (worker.max_restarts={self.cfg.worker.max_restarts})", dead=True)
        self._stats_refs[i], self._stats_sent[i] = None, None
        return True

    def latest_weights(self) -> Weights:
        """The newest published weights (fetched only when newer than the ones the driver holds)."""
        from a2cper_dist.runtime.actors import resolve

        ray = self.ray
        have = -1 if self._weights is None else self._weights.version
        try:
            refs = ray.get(self.learner.newer_weights_ref.remote(have), timeout=30)
            if refs:
                self._weights = resolve(refs[0], timeout=30)  # inline, or one put's ref (actors.weights_reply)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError) as exc:
            raise BackendError(f"cannot fetch the learner's weights: {exc}") from None
        if self._weights is None:
            raise BackendError("the learner has published no weights")
        return self._weights

    def checkpoint(self) -> tuple[bytes, bytes]:
        """(learner bytes, replay bytes); the learner pauses only while its state is copied."""
        ray = self.ray
        try:
            learner, *parts = ray.get([self.learner.checkpoint.remote(), *(r.snapshot.remote() for r in self.replays)],
                                      timeout=300)
            return learner, store.stores_to_bytes(parts)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError) as exc:
            raise BackendError(f"checkpoint failed: {exc}") from None

    def placement(self) -> dict[str, Any]:
        """Node id of each actor."""
        ray = self.ray
        try:
            learner, *nodes = ray.get([a.node_id.remote() for a in [self.learner, *self.replays, *self.shells]],
                                      timeout=30)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError) as exc:
            raise BackendError(f"cannot ask the actors where they run: {exc}") from None
        replays, shells = nodes[:len(self.replays)], nodes[len(self.replays):]
        where = {"learner": learner, "replay": replays[0], "workers": [shells[g] for g in self.shell_of]}
        return where if len(replays) == 1 else {**where, "replay_shards": replays}

    def describe(self) -> str:
        nodes = len(set(self.placement()["workers"]))
        shared = f" in {len(self.shells)} processes" if len(self.shells) < len(self.workers) else ""
        return f"Ray {self.ray.__version__}, {len(self.workers)} env workers{shared} on {nodes} node(s)"

    def stop(self) -> None:
        """Stops every actor, and waits (up to ``STOP_WAIT_S``) until Ray reports each dead, so that a run
        started next on the same cluster finds their resources free (one actor's failure stops no other)."""
        ray = self.ray
        actors = [*self.shells, self.learner, *self.replays]
        stops = []
        for actor in [*self.shells, self.learner]:
            try:
                stops.append(actor.stop.remote())
            except Exception:  # already dead or unreachable: the kill below is what counts
                pass
        # Their loops end before the replay goes: a learner whose sample request met a killed replay printed a
        # traceback at the end of a run that had solved. A dead or cut-off actor only delays the kill by this wait.
        try:
            ray.wait(stops, num_returns=len(stops), timeout=STOP_GRACE_S)
        except Exception:  # the cluster is going or gone: the kills and the shutdown below still run
            pass
        self._kill_all(actors)
        deadline = time.monotonic() + STOP_WAIT_S
        for actor in actors:
            while time.monotonic() < deadline:
                try:
                    ray.get(actor.ready.remote(), timeout=max(deadline - time.monotonic(), 0.1))
                except ray.exceptions.RayActorError:
                    break  # dead: its resources are back
                except Exception:
                    break  # timed out, or the cluster is gone
                time.sleep(0.1)  # answered: the kill is still on its way
        if self.owns_ray:
            ray.shutdown()
