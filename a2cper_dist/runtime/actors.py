"""The only module that applies ``ray.remote``: thin shells over the plain classes.

Each shell's long-running loop runs in a daemon thread started by its
constructor, so a restarted actor (Ray re-runs ``__init__``) resumes by itself
and the actor's methods stay free for stats and weight requests.

Ray imports this module in every actor process. Only the learner needs torch, so the learner's
modules are imported inside ``LearnerShell``: the replay's and the env workers' processes never
import torch (``tests/unit/test_worker.py`` checks it), and start sooner.
"""

from __future__ import annotations

import asyncio
import os
import threading
import time
import uuid
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np
import ray

from a2cper_dist.config import Config
from a2cper_dist.replay import store
from a2cper_dist.replay.shards import shard_of
from a2cper_dist.replay.store import make_store
from a2cper_dist.runtime.loops import LearnerLoop, WeightsBoard, WorkerLoop, adopts_at_episode_end
from a2cper_dist.runtime.types import EpisodeStats, SampledBatch, TransitionBatch, Weights
from a2cper_dist.runtime.worker import EnvWorker

if TYPE_CHECKING:
    from a2cper_dist.runtime.learner import Learner

WAIT_SLICE_S = 0.5


class _Placement:
    """Where an actor runs, for the driver's summary and the multi-node tests."""

    def node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()

    def pid(self) -> int:
        return os.getpid()

    def ready(self) -> bool:
        return True


class ReplayShell:
    """Async actor: waiting inserts and samples park on a condition, not in a poll loop."""

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int, state: bytes | None = None) -> None:
        self.replay = make_store(cfg, obs_dim, num_actions) if state is None else \
            store.from_bytes(state, cfg, obs_dim, num_actions, source="checkpoint replay.msgpack")
        self._cond: asyncio.Condition | None = None
        self.retired: set[int] = set()
        """Workers the driver retired: their pushes are dropped (counted in ``retired_pushes_dropped``)."""
        self.dropped = 0

    def _condition(self) -> asyncio.Condition:
        if self._cond is None:
            self._cond = asyncio.Condition()
        return self._cond

    async def add(self, batch: TransitionBatch, worker: int | None = None) -> int:
        """Stores ``batch`` once the rate limiter lets it in; a push of a retired ``worker`` is dropped."""
        cond = self._condition()
        async with cond:
            if worker not in self.retired and not self.replay.limiter.can_insert():
                self.replay.limiter.insert_waits += 1
                await cond.wait_for(lambda: worker in self.retired or self.replay.limiter.can_insert())
            if worker in self.retired:
                self.dropped += 1
                return self.replay.inserted
            self.replay.add(batch)
            cond.notify_all()
        return self.replay.inserted

    async def retire_worker(self, worker: int) -> None:
        """Drops every push of ``worker`` from now on, those waiting for the rate limiter included."""
        cond = self._condition()
        async with cond:
            self.retired.add(worker)
            cond.notify_all()

    async def sample(self, num_batches: int, priorities: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                     wait_s: float | None = None) -> SampledBatch | None:
        """``num_batches`` batches once the rate limiter lets them out; ``priorities`` (indices, generations,
        priorities of earlier batches: ``LearnerLoop`` sends them with its next request) are applied first.
        ``wait_s``: wait at most this long, then answer None (a replay shard: the learner asks another)."""
        if priorities is not None:
            self.replay.update_priorities(*priorities)
        cond = self._condition()
        async with cond:
            if not self.replay.limiter.can_sample(num_batches):
                self.replay.limiter.sample_waits += 1
                try:
                    await asyncio.wait_for(cond.wait_for(lambda: self.replay.limiter.can_sample(num_batches)),
                                           wait_s)
                except asyncio.TimeoutError:
                    return None
            out = self.replay.sample(num_batches)
            cond.notify_all()
        return out

    async def update_priorities(self, indices: np.ndarray, generations: np.ndarray, priorities: np.ndarray) -> int:
        return self.replay.update_priorities(indices, generations, priorities)

    async def stats(self) -> dict[str, float]:
        return {**self.replay.stats(), "retired_pushes_dropped": self.dropped}

    async def snapshot(self) -> bytes:
        """The whole replay, exactly; no insert or sample interleaves (this coroutine never awaits)."""
        return store.to_bytes(self.replay)

    async def node_id(self) -> str:
        return ray.get_runtime_context().get_node_id()

    async def pid(self) -> int:
        return os.getpid()

    async def ready(self) -> bool:
        return True


INLINE_WEIGHTS_BYTES = 96 * 1024
"""Weights whose arrays hold at most this many bytes may travel inside each long-poll's reply (Ray sends a reply
under 100 KiB inline); larger ones are put in the object store once per version and every reply carries the same
ref. A ref costs each adoption a second lookup through the learner (the owner) and the borrow bookkeeping on both
sides, about twice the CPU: ``bench/results/adoption-inline-20261221.json``."""
INLINE_PUBLICATION_BYTES = 2 * 1024 * 1024
"""...and only while one copy per worker stays under this many bytes a publication: past it (CartPole's 66 KB at 32
workers and more) the learner's outgoing bytes would grow with the workers, so a put goes to each node once."""


def weights_nbytes(weights: Weights) -> int:
    """The bytes of a publication's arrays (its state dict and its acting form)."""
    return sum(np.asarray(a).nbytes for form in (weights.state, weights.acting or {}) for a in form.values())


def weights_reply(weights: Weights, copies: int = 1) -> Weights | ray.ObjectRef:
    """What the learner's weights calls answer with: the weights themselves when small enough to send ``copies``
    times (one per worker), else one object-store put."""
    n = weights_nbytes(weights)
    return weights if n <= INLINE_WEIGHTS_BYTES and n * copies <= INLINE_PUBLICATION_BYTES else ray.put(weights)


def resolve(reply: Any, timeout: float | None = None) -> Any:
    """The weights a reply of ``weights_reply`` stands for (``timeout``: of the fetch of a ref)."""
    return ray.get(reply, timeout=timeout) if isinstance(reply, ray.ObjectRef) else reply


class RayTransport:
    """``loops.Transport`` over Ray: a call is ``actor.method.remote``, its handle an ObjectRef."""

    def call(self, target: Any, method: str, *args: Any) -> ray.ObjectRef:
        return getattr(target, method).remote(*args)

    def done(self, handle: ray.ObjectRef, timeout: float = 0.0) -> bool:
        return bool(ray.wait([handle], timeout=timeout)[0])

    def get(self, handle: ray.ObjectRef) -> Any:
        return ray.get(handle)


class LearnerShell(_Placement):
    """Runs ``loops.LearnerLoop`` in a thread: one sample request stays in flight while the current batch trains.

    A threaded actor: ``wait_newer_weights_ref`` long-polls (each worker keeps one call
    parked here until a newer version exists), so workers adopt new weights as
    soon as they are published without a stream of polling calls.
    """

    def __init__(self, cfg: Config, obs_dim: int, num_actions: int, replays: list[Any],
                 state: bytes | None = None) -> None:
        """``replays``: the replay actors' handles, one per shard (``replay.shards``)."""
        from a2cper_dist.persist.learner_codec import load_learner
        from a2cper_dist.runtime.learner import Learner

        self.cfg = cfg
        self.learner: Learner = Learner(cfg, obs_dim, num_actions, auto_compile="background")
        if state is not None:
            load_learner(self.learner, state, source="checkpoint learner.pt")
        self._lock = threading.Lock()  # an update and a checkpoint never interleave
        self._published = threading.Condition()  # around the board: publishes wake the parked long-polls
        processes = -(-cfg.worker.num_workers // cfg.worker.workers_per_process)  # one long-poll each: LongPollFeed
        self.board = WeightsBoard(put=lambda w: weights_reply(w, processes))
        self._publish(self.learner.publish())
        self.loop = LearnerLoop(self.learner, replays, RayTransport(), cfg.learner.batches_per_call,
                                cfg.learner.prefetch, self._publish, self._lock)
        self._stop = threading.Event()
        self._error: str | None = None
        self.started = time.perf_counter()
        self._thread = threading.Thread(target=self._loop, name="learner", daemon=True)
        self._thread.start()

    def _publish(self, weights: Weights) -> None:
        with self._published:
            self.board.publish(weights)
            self._published.notify_all()

    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                if not self.loop.step():
                    self.loop.wait(WAIT_SLICE_S)
        except Exception as exc:  # reported through stats(); the driver decides
            if self._stop.is_set():
                return  # the run is stopping: the replay may already be gone, nothing to report
            self._error = f"{type(exc).__name__}: {exc}"
            raise

    def checkpoint(self) -> bytes:
        """The learner's exact state, taken between two updates."""
        from a2cper_dist.persist.learner_codec import save_learner

        with self._lock:
            return save_learner(self.learner)

    def newer_weights_ref(self, have_version: int) -> list[Any] | None:
        """The newest weights as ``[reply]`` (``weights_reply``) when newer than ``have_version``, else None; never
        waits."""
        with self._published:
            return self.board.newer_weights_ref(have_version)

    def wait_newer_weights_ref(self, have_version: int, timeout_s: float = 5.0) -> list[Any] | None:
        """Like ``newer_weights_ref``, but waits up to ``timeout_s`` for a version newer than ``have_version``."""
        with self._published:
            self._published.wait_for(lambda: self.board.newer_than(have_version), timeout_s)
            return self.board.newer_weights_ref(have_version)

    def stats(self) -> dict[str, Any]:
        return {**self.learner.stats(), "wall_seconds": time.perf_counter() - self.started, "error": self._error}

    def stop(self) -> None:
        self._stop.set()
        with self._published:  # wakes the parked wait_newer_weights_ref calls: they answer at once
            self.board.closed = True
            self._published.notify_all()
        self._thread.join(timeout=5)


class LongPollFeed:
    """``loops.WeightsFeed`` over Ray, one per worker process: a thread keeps one ``wait_newer_weights_ref`` call
    parked on the learner and holds the newest weights it brought, which every worker of the process adopts at its
    next step. The learner then answers each publication once per process, not once per worker, and a worker's step
    makes no Ray call for its weights."""

    CALL_TIMEOUT_S = 60.0
    """A long-poll the learner has not answered in this long (its own wait is 5 s) is sent again."""

    def __init__(self, learner: Any, stop: threading.Event) -> None:
        self.learner, self.stop = learner, stop
        self.weights: Weights | None = None
        self.error: BaseException | None = None
        self._came = threading.Event()
        self._thread = threading.Thread(target=self._run, name="weights", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self.stop.is_set():
                have = -1 if self.weights is None else self.weights.version
                call = self.learner.wait_newer_weights_ref.remote(have)
                try:
                    reply = ray.get(call, timeout=self.CALL_TIMEOUT_S)
                except ray.exceptions.GetTimeoutError:
                    continue  # its node vanished without a word, say: ask again (a dead learner raises)
                if reply:
                    self.weights = resolve(reply[0], timeout=self.CALL_TIMEOUT_S)
                    self._came.set()
                else:
                    self.stop.wait(0.05)  # nothing newer: its wait timed out, or the learner is stopping
        except Exception as exc:  # each worker's next step raises it: the supervisor restarts the process
            self.error = exc
            self._came.set()

    def offer(self, weights: Weights) -> None:
        """Weights to act with until the learner's first come (``learner.initial_weights``); ignored once any came.
        (Should the learner's land between the check and the set, the next long-poll asks newer than these and
        brings the learner's again.)"""
        if self.weights is None:
            self.weights = weights
            self._came.set()

    def newer(self, have_version: int) -> Weights | None:
        if self.error is not None:
            raise self.error
        weights = self.weights
        return weights if weights is not None and weights.version > have_version else None

    def first(self, timeout: float) -> Weights | None:
        self._came.wait(timeout)
        return self.newer(-1)


class _WorkerSlot:
    """One env worker of a shell: its ``loops.WorkerLoop``, run in a thread of its own until its budget is spent."""

    def __init__(self, cfg: Config, index: int, replay: Any, feed: LongPollFeed, max_env_steps: int, segment: int,
                 start_env_steps: int, incarnation: int, carried: bool, incarnation_id: str,
                 restarts: int = 0) -> None:
        self.worker = EnvWorker(cfg, index, segment, start_env_steps, incarnation)
        self.incarnation_id = incarnation_id
        """What ``stats`` reports: new at each restart of the process, or of this loop alone (``restarts``)."""
        self.restarts = restarts
        """Restarts of this loop alone inside the live process (``EnvWorkerShell.restart``)."""
        self.stop = threading.Event()
        self.error: str | None = None
        self.lock = threading.Lock()
        self.loop = WorkerLoop(self.worker, replay, feed, RayTransport(), cfg.worker.max_pushes_in_flight,
                               max_env_steps, self.lock, adopts_at_episode_end(cfg))
        # Ray re-runs __init__ with the first incarnation's arguments: a re-created worker adopts the newest
        # weights, then waits for the driver's first budget, which carries how far the run got (schedules
        # such as DQN's epsilon go on from there, not from the segment's start).
        self.carried = threading.Event()
        if carried:
            self.carried.set()
        self.running = True
        self.thread = self._start()

    def _start(self) -> threading.Thread:
        thread = threading.Thread(target=self._loop, name=f"worker-{self.worker.index}", daemon=True)
        thread.start()
        return thread

    def set_budget(self, max_env_steps: int, run_env_steps: int | None) -> None:
        with self.lock:
            self.loop.budget = max_env_steps
            if not self.carried.is_set() and run_env_steps is not None:
                self.worker.start_env_steps = run_env_steps
                self.carried.set()
            if not self.running and self.error is None and not self.stop.is_set() and not self.loop.spent():
                self.running = True
                self.thread = self._start()

    def _loop(self) -> None:
        try:
            self.loop.start()
            while not self.carried.wait(WAIT_SLICE_S):
                if self.stop.is_set():
                    return
            while not self.stop.is_set():
                with self.lock:
                    if self.loop.spent():
                        self.running = False  # under the lock: set_budget then knows to start a new loop
                        return
                if not self.loop.step():
                    self.loop.wait(WAIT_SLICE_S)
        except Exception as exc:  # the supervisor restarts this actor, and the driver prints this one line
            self.error = f"{type(exc).__name__}: {exc}"
            self.running = False

    def join(self) -> None:
        self.thread.join(timeout=5)

    def close(self) -> None:
        """Closes the envs of a loop that has ended (a vector env's subprocesses with them)."""
        try:
            self.worker.close()
        except Exception:  # the env that failed the loop may fail its close too: the new loop has envs of its own
            pass


NAME_WAIT_S = 30.0
"""How long a shell waits for the replay's and the learner's names: on the run's own embedded Ray the driver creates
the shells first (so that they get Ray's first worker processes and step sooner) and names the other two right
after (``backends.RayBackend._start_actors``)."""


def named_actor(name: str, wait_s: float = NAME_WAIT_S) -> Any:
    """``ray.get_actor(name)``, waiting up to ``wait_s`` for the name to be registered."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return ray.get_actor(name)
        except ValueError:  # not registered yet
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.02)


class EnvWorkerShell(_Placement):
    """Hosts the env workers ``indices`` (``worker.workers_per_process`` of them, or fewer in the last shell), each
    running ``loops.WorkerLoop`` in its own thread until its share of the env-step budget is spent.

    A method's ``slot`` is the worker's place in ``indices``. A restart of the process (a kill, a hang) re-creates
    every worker of the shell, each a new incarnation; a loop that failed while the process lives is restarted alone
    in its thread (``restart``), so the shell's other workers go on and keep their restarts.
    """

    def __init__(self, cfg: Config, indices: list[int], replay_names: list[str], learner_name: str,
                 max_env_steps: list[int], segment: int = 0, start_env_steps: int = 0) -> None:
        """``replay_names``: the replay actors' names, one per shard; worker ``i`` pushes to ``shards.shard_of``'s."""
        self.cfg = cfg
        self.incarnation = uuid.uuid4().hex
        # A re-created actor seeds its envs from its own incarnation number: it must not replay the first's episodes.
        with warnings.catch_warnings():  # Ray 2.61 warns that the property reads its deprecated actor_id
            warnings.simplefilter("ignore", DeprecationWarning)
            again = ray.get_runtime_context().was_current_actor_reconstructed
        # Looked up by name rather than passed in: Ray keeps handle arguments in the object store,
        # which a restarted actor could lose.
        self.replays = {s: named_actor(replay_names[s])
                        for s in sorted({shard_of(i, len(replay_names)) for i in indices})}
        self.learner = named_actor(learner_name)
        self._stop = threading.Event()
        self.feed = LongPollFeed(self.learner, self._stop)
        reseed = int(self.incarnation[:8], 16) if again else 0
        self.segment = segment
        self.slots = [_WorkerSlot(cfg, index, self._replay_of(index), self.feed, budget, segment, start_env_steps,
                                  reseed, carried=not again, incarnation_id=self.incarnation)
                      for index, budget in zip(indices, max_env_steps, strict=True)]

    def restart(self, slot: int) -> bool:
        """Starts worker ``slot`` again in its thread after its loop failed, the shell's other workers untouched:
        new envs with seeds of a new incarnation, the newest weights, and a new incarnation id, so the driver counts
        the restart; it steps once the driver has sent its budget. False, and nothing done, once the worker has had
        ``worker.max_restarts`` restarts of its own in this process (the driver then retires it)."""
        old = self.slots[slot]
        if old.restarts >= self.cfg.worker.max_restarts:
            return False
        old.stop.set()
        old.join()
        old.close()
        restarts = old.restarts + 1
        index = old.worker.index
        self.slots[slot] = _WorkerSlot(self.cfg, index, self._replay_of(index), self.feed, 0, self.segment,
                                       old.worker.start_env_steps, int(uuid.uuid4().hex[:8], 16), carried=False,
                                       incarnation_id=f"{self.incarnation}-{restarts}", restarts=restarts)
        return True

    def _replay_of(self, worker: int) -> Any:
        """The replay shard worker ``worker`` pushes to."""
        return self.replays[shard_of(worker, self.cfg.replay.shards)]

    def take_initial_weights(self, weights: Weights) -> None:
        """A fresh run's first weights from the driver (``learner.initial_weights``): the workers step with them
        while the learner's process still starts. A method, not a constructor argument: a re-created shell is not
        handed them again, and Ray need not keep them for its restarts."""
        self.feed.offer(weights)

    def set_budget(self, max_env_steps: int, run_env_steps: int | None = None, slot: int = 0) -> None:
        """The env-step budget of worker ``slot``'s incarnation (the supervisor's share for it); a loop that had
        spent a smaller one starts again. ``run_env_steps``: the run's env steps so far, which a re-created
        incarnation's schedules start from (it steps only once it has them)."""
        self.slots[slot].set_budget(max_env_steps, run_env_steps)

    def schedule_env_steps(self, slot: int = 0) -> int:
        """The run's env steps as worker ``slot``'s schedules (DQN's epsilon) see them."""
        s = self.slots[slot]
        with s.lock:
            return s.worker.run_env_steps()

    def stats(self, slot: int = 0) -> tuple[EpisodeStats, str | None, bool, str]:
        """Worker ``slot``'s (episode stats, error or None, whether its loop is still running, incarnation id).

        The incarnation id is new each time Ray (re)creates the actor and each time the loop is restarted alone
        (``restart``), so the driver can count restarts.
        """
        s = self.slots[slot]
        with s.lock:
            return s.worker.stats(), s.error, s.running, s.incarnation_id

    def retire(self, slot: int) -> None:
        """Stops worker ``slot`` for good (the driver retired it; the others of the shell go on)."""
        self.slots[slot].stop.set()

    def stop(self) -> None:
        self._stop.set()
        for s in self.slots:  # every loop told first, so they end together
            s.stop.set()
        for s in self.slots:
            s.join()


TASK_EVENTS = False
"""Ray records every actor call as a task event, kept by gcs_server up to 100k tasks (and buffered
by the caller). These actors make hundreds of calls a second, so with events on, gcs_server's
memory grew for the whole 20-minute soak benchmark; the run's own metrics cover what they showed."""


def remote_classes(cfg: Config) -> tuple[Any, Any, Any]:
    """The three shells as Ray actor classes with the configured resources."""
    res = cfg.resources
    # The ignores below: Ray's stub for ray.remote lacks the actor options max_concurrency and
    # enable_task_events, which ray.remote accepts.
    replay = ray.remote(  # type: ignore[call-overload]
        num_cpus=res.replay_cpus, resources=dict(res.replay_resources) or None, max_concurrency=1000,
        enable_task_events=TASK_EVENTS)(ReplayShell)
    custom = dict(res.learner_resources)
    gpus = custom.pop("GPU", 0.0)
    learner = ray.remote(  # type: ignore[call-overload]
        num_cpus=res.learner_cpus, num_gpus=gpus, resources=custom or None,
        max_concurrency=cfg.worker.num_workers + 4, enable_task_events=TASK_EVENTS)(LearnerShell)
    worker = ray.remote(  # type: ignore[call-overload]
        num_cpus=res.worker_cpus, max_restarts=cfg.worker.max_restarts, enable_task_events=TASK_EVENTS)(EnvWorkerShell)
    return replay, learner, worker
