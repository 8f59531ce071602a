"""The two data loops, written once, with the transport injected: Ray actors, or direct calls in one process.

``WorkerLoop``: step the envs, push each chunk to the replay (at most ``max_pushes_in_flight``
unanswered), and adopt the newest weights its ``WeightsFeed`` holds (the ``WeightsBoard`` itself
in-process; on Ray one long-poll per process, ``actors.LongPollFeed``, kept open by a thread). ``LearnerLoop``: keep one
sample request in flight (``prefetch``) while the current batch trains, send its priorities back with
the next request, publish the weights every ``publish_every`` updates.

A ``step`` never blocks: it returns False when it could not go on (a push or a sample not
answered yet, the budget spent), and the caller waits (``wait``) or does something else. The Ray
shells call ``step`` in their thread; the in-process backend calls the workers' and the
learner's in turn, through ``LocalTransport``, which runs each call on the object itself as
soon as the object could have answered it: a replay add once the rate limiter lets it in, a
sample once it lets it out. No Ray here.
"""

from __future__ import annotations

import collections
import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from a2cper_dist.algos.defaults import ON_POLICY
from a2cper_dist.config import Config
from a2cper_dist.replay.shards import ShardPicker
from a2cper_dist.runtime.types import SampledBatch, Weights
from a2cper_dist.runtime.worker import EnvWorker

if TYPE_CHECKING:
    from a2cper_dist.runtime.learner import Learner  # torch: the workers' processes import this module


class Transport(Protocol):
    """How a loop calls the replay and the learner: an asynchronous call, its state, its value."""

    def call(self, target: Any, method: str, *args: Any) -> Any:
        """Sends ``target.method(*args)``; returns a handle at once."""

    def done(self, handle: Any, timeout: float = 0.0) -> bool:
        """Whether the call has answered, waiting up to ``timeout`` seconds for it."""

    def get(self, handle: Any) -> Any:
        """The answer of a call that is done (its exception raised)."""


# -- in one process -----------------------------------------------------------------------------------


@dataclass
class LocalCall:
    target: LocalActor
    method: str
    args: tuple
    finished: bool = False
    value: Any = None
    error: BaseException | None = None


class LocalActor:
    """An object called through ``LocalTransport``: ``waits[method](*args)`` says when a call may run
    (the condition its actor would wait on); a method without one runs at once."""

    def __init__(self, obj: Any, waits: dict[str, Callable[..., bool]] | None = None) -> None:
        self.obj, self.waits = obj, waits or {}


@dataclass
class LocalTransport:
    """Direct calls, each run as soon as its target could answer it, in the order they were sent."""

    pending: list[LocalCall] = field(default_factory=list)

    def call(self, target: LocalActor, method: str, *args: Any) -> LocalCall:
        handle = LocalCall(target, method, args)
        self.pending.append(handle)
        self.drain()
        return handle

    def done(self, handle: LocalCall, timeout: float = 0.0) -> bool:
        if not handle.finished:
            self.drain()  # nothing else would answer it in this process: never waits
        return handle.finished

    def get(self, handle: LocalCall) -> Any:
        if not self.done(handle):
            raise RuntimeError(f"{handle.method} has not answered")
        if handle.error is not None:
            raise handle.error
        return handle.value

    def drain(self) -> None:
        """Runs every pending call that may run, and again while one answered (it may let others run)."""
        progressed = True
        while progressed and self.pending:
            progressed = False
            for handle in list(self.pending):
                wait = handle.target.waits.get(handle.method)
                if wait is not None and not wait(*handle.args):
                    continue
                self.pending.remove(handle)
                try:
                    handle.value = getattr(handle.target.obj, handle.method)(*handle.args)
                except Exception as exc:  # handed to whoever gets the call's value, as Ray does
                    handle.error = exc
                handle.finished, progressed = True, True


class WeightsFeed(Protocol):
    """Where a worker finds new weights: asked at each step, so it never waits."""

    def newer(self, have_version: int) -> Weights | None:
        """The newest weights when newer than ``have_version``, else None (raises what stopped the feed)."""

    def first(self, timeout: float) -> Weights | None:
        """The first weights, waiting up to ``timeout`` seconds for them (None if none came)."""


class WeightsBoard:
    """The newest published weights, and the long-polls that wait for a version newer than theirs.

    ``put`` turns weights into what a call answers with (a Ray object ref in the learner actor; the
    weights themselves in-process). Its own lock is the caller's concern (``LearnerShell`` holds a
    condition around it); in-process everything runs in one thread.
    """

    ref: Any
    """What ``put`` made of the newest weights (None before the first ``publish``)."""

    def __init__(self, put: Callable[[Weights], Any] = lambda w: w) -> None:
        self.put = put
        self.version, self.updates, self.ref = -1, 0, None
        self.closed = False

    def publish(self, weights: Weights) -> None:
        """One ``put`` per version, whatever the number of workers: each long-poll answers with the same ref."""
        weights = weights._replace(published_at=time.time())
        self.version, self.updates, self.ref = weights.version, weights.updates, self.put(weights)

    def newer_than(self, have_version: int) -> bool:
        return self.version > have_version or self.closed

    def newer_weights_ref(self, have_version: int) -> list[Any] | None:
        """``[ref]`` of the newest weights when newer than ``have_version``, else None; never waits."""
        return [self.ref] if self.newer(have_version) is not None else None

    def newer(self, have_version: int) -> Weights | None:
        """``WeightsFeed`` in-process, where ``put`` keeps the weights themselves: a worker sees a publication at its
        next step."""
        return self.ref if self.version > have_version else None

    def first(self, timeout: float = 0.0) -> Weights | None:
        return self.ref


def adopts_at_episode_end(cfg: Config) -> bool:
    """Whether the workers hold new weights until an episode ends (on-policy algorithms, ``staleness=episode``)."""
    return cfg.run.algo in ON_POLICY and cfg.baselines.staleness == "episode"


class LocalReplay:
    """The replay store as the loops call it, in-process: ``add(batch, worker)`` as on the Ray replay
    actor (no worker is retired in one process, so every push is stored)."""

    def __init__(self, store: Any) -> None:
        self.store = store

    def add(self, batch: Any, worker: int | None = None) -> Any:
        return self.store.add(batch)

    def sample(self, num_batches: int, priorities: tuple[Any, Any, Any] | None = None,
               wait_s: float | None = None) -> Any:
        """With ``wait_s`` (a replay shard) a sample the rate limiter holds back answers None at once."""
        if priorities is not None:
            self.store.update_priorities(*priorities)
        if wait_s is not None and not self.store.limiter.can_sample(num_batches):
            return None
        return self.store.sample(num_batches)

    def update_priorities(self, *args: Any) -> Any:
        return self.store.update_priorities(*args)


def local_replay(replay: Any) -> LocalActor:
    """The replay store in-process: an add waits for the rate limiter to let it in, a sample to let it out."""
    def may_sample(k: int, priorities: Any = None, wait_s: float | None = None) -> bool:
        return wait_s is not None or replay.limiter.can_sample(k)

    return LocalActor(LocalReplay(replay), {"add": lambda batch, *_: replay.limiter.can_insert(),
                                            "sample": may_sample})


# -- the loops ---------------------------------------------------------------------------------------


class WorkerLoop:
    """One env worker's loop: steps, pushes, weights.

    ``feed``: where new weights appear (``WeightsFeed``). ``budget``: env steps this incarnation may take (the
    shell changes it). ``lock``: held while the worker steps or adopts weights (a shell's stats calls read the
    worker from another thread).
    """

    FIRST_WEIGHTS_S = 1.0

    def __init__(self, worker: EnvWorker, replay: Any, feed: WeightsFeed, transport: Transport,
                 max_pushes_in_flight: int, budget: int, lock: Any = None, at_episode_end: bool = False) -> None:
        self.worker, self.replay, self.feed, self.t = worker, replay, feed, transport
        self.max_pushes, self.budget = max_pushes_in_flight, budget
        self.lock = lock if lock is not None else contextlib.nullcontext()
        self.at_episode_end = at_episode_end
        """Each env adopts new weights at its own episode end (``baselines.staleness=episode``)."""
        self.held: Weights | None = None
        self.pushes: collections.deque = collections.deque()

    def start(self) -> None:
        """Adopts the first weights before the first step (waits for them)."""
        while (weights := self.feed.first(self.FIRST_WEIGHTS_S)) is None:
            pass
        self._set(weights)

    def step(self) -> bool:
        """One step of every env and its chunks sent; False if the budget is spent or the replay has not
        answered ``max_pushes_in_flight`` pushes."""
        if self.held is not None:
            with self.lock:
                if self.worker.offer_at_episode_ends(self.held):  # False while an env acts with older weights
                    self.held = None
        newer = self.feed.newer(self.worker.newest_version if self.held is None else self.held.version)
        if newer is not None:
            if self.at_episode_end:
                self.held = newer
            else:
                self._set(newer)
        while len(self.pushes) >= self.max_pushes and self.t.done(self.pushes[0]):  # asked only when full
            self.t.get(self.pushes.popleft())
        if len(self.pushes) >= self.max_pushes or self.worker.env_steps >= self.budget:
            return False
        with self.lock:
            self.worker.step()
            chunks = self.worker.take_chunks()
        for chunk in chunks:
            self.pushes.append(self.t.call(self.replay, "add", chunk, self.worker.index))
        return True

    def wait(self, timeout: float) -> None:
        """Waits up to ``timeout`` for the oldest push (what a full window waits on)."""
        if self.pushes:
            self.t.done(self.pushes[0], timeout)
        else:
            time.sleep(timeout)

    def spent(self) -> bool:
        return self.worker.env_steps >= self.budget

    def _set(self, weights: Weights) -> None:
        with self.lock:
            self.worker.set_weights(weights)
        self.held = None


SHARD_WAIT_S = 0.05
"""How long a replay shard holds a sample request its rate limiter does not let out before it answers None."""


class LearnerLoop:
    """The learner's loop: sample, update, priorities back, publish.

    The new priorities of a batch go to the replay with the next sample request (``sample(k, priorities)``
    applies them, then samples): one call per ``batches_per_call`` updates instead of two. With ``prefetch`` the
    request for the next batches is already out while the current ones train, so a batch's priorities reach the
    replay before the request after that, as they did when each went on its own call.

    ``replays``: the replay's shards (one unless ``replay.shards`` > 1). Each request goes to one, picked in
    proportion to their priority masses (``replay.shards.ShardPicker``); a batch's priorities go to the shard it
    came from, with the next request if that goes there too, else on their own call.

    ``publish``: called with the learner's new weights (the Ray shell puts them in the object store
    and wakes the long-polls; in-process they go on the board). ``lock``: held around each update,
    so that a checkpoint taken from another thread falls between two.
    """

    def __init__(self, learner: Learner, replays: list[Any], transport: Transport, batches_per_call: int,
                 prefetch: bool, publish: Callable[[Weights], None], lock: Any = None) -> None:
        self.learner, self.replays, self.t = learner, replays, transport
        self.k, self.prefetch, self.publish = batches_per_call, prefetch, publish
        self.lock = lock if lock is not None else contextlib.nullcontext()
        self.picker = ShardPicker(len(replays))
        self.next_sample: Any = None
        self.next_shard = 0
        self.priorities: tuple[int, tuple[Any, Any, Any]] | None = None
        """(shard, (indices, generations, priorities)) of the last batches trained on, not sent yet."""
        self.sent: collections.deque = collections.deque()
        """Priorities sent on their own (to a shard the next request did not go to), not answered yet."""

    def _request(self) -> Any:
        shard = self.picker.pick() if len(self.replays) > 1 else 0
        priorities, self.priorities = self.priorities, None
        if priorities is not None and priorities[0] != shard:
            self.sent.append(self.t.call(self.replays[priorities[0]], "update_priorities", *priorities[1]))
            priorities = None
        self.next_shard = shard
        args: tuple = (self.k, None if priorities is None else priorities[1])
        if len(self.replays) > 1:
            # A shard whose rate limiter holds the learner back (its workers are spent, retired, or slower)
            # answers None after SHARD_WAIT_S rather than wait for inserts that may never come; the learner then
            # asks the others (ShardPicker.starved).
            args += (SHARD_WAIT_S,)
        return self.t.call(self.replays[shard], "sample", *args)

    def step(self) -> bool:
        """One update if a sample has answered; False if none has yet."""
        while self.sent and self.t.done(self.sent[0]):
            self.t.get(self.sent.popleft())  # raises what the replay raised on them
        if self.next_sample is None:
            self.next_sample = self._request()
        if not self.t.done(self.next_sample):
            return False
        sampled: SampledBatch | None = self.t.get(self.next_sample)  # raises what the replay raised on priorities
        shard = self.next_shard
        if sampled is None:  # a shard held back by its rate limiter: ask the next one
            self.picker.starved(shard)
            self.next_sample = self._request()
            return False
        if len(self.replays) > 1:
            self.picker.observe(shard, sampled.mass)
        self.next_sample = self._request() if self.prefetch else None
        with self.lock:
            before = self.learner.updates
            prios = self.learner.update(sampled)
        if prios is not None:
            self.priorities = (shard, (sampled.indices, sampled.generations, prios))
        if self.learner.should_publish(before):
            self.publish(self.learner.publish())
        return True

    def flush(self) -> None:
        """Sends the priorities not sent yet on their own and waits for the replay to take them (before a checkpoint
        of the replay that must hold them)."""
        if self.priorities is not None:
            (shard, priorities), self.priorities = self.priorities, None
            self.sent.append(self.t.call(self.replays[shard], "update_priorities", *priorities))
        while self.sent:
            while not self.t.done(self.sent[0], 1.0):
                pass
            self.t.get(self.sent.popleft())

    def wait(self, timeout: float) -> None:
        """Waits up to ``timeout`` for the sample in flight."""
        if self.next_sample is not None:
            self.t.done(self.next_sample, timeout)
