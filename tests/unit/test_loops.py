"""The data loops with the in-process transport: what runs when, backpressure, prefetch order, long-polls."""

from __future__ import annotations

import numpy as np
import pytest

from a2cper_dist import config
from a2cper_dist.replay.store import make_store
from a2cper_dist.runtime.backends import InProcessBackend
from a2cper_dist.runtime.envs import check_env
from a2cper_dist.runtime.learner import Learner
from a2cper_dist.runtime.loops import (
    LearnerLoop,
    LocalActor,
    LocalReplay,
    LocalTransport,
    WeightsBoard,
    WorkerLoop,
    local_replay,
)
from a2cper_dist.runtime.types import Weights
from a2cper_dist.runtime.worker import EnvWorker


class Log:
    def __init__(self) -> None:
        self.calls: list[str] = []
        self.open = False

    def add(self, x: int) -> int:
        self.calls.append(f"add {x}")
        return x

    def fail(self) -> None:
        raise ValueError("no")


def test_a_local_call_runs_once_its_target_could_answer_it_in_the_order_sent():
    log = Log()
    t = LocalTransport()
    gated = LocalActor(log, {"add": lambda x: log.open or x == 0})
    first, second, third = (t.call(gated, "add", x) for x in (1, 0, 2))
    assert log.calls == ["add 0"] and t.done(second) and not t.done(first)
    log.open = True
    assert t.done(third) and log.calls == ["add 0", "add 1", "add 2"] and t.get(first) == 1
    failing = t.call(LocalActor(log), "fail")
    with pytest.raises(ValueError, match="no"):
        t.get(failing)


def test_the_board_is_the_in_process_weights_feed_each_version_seen_once():
    board = WeightsBoard()
    assert board.first() is None and board.newer(-1) is None
    board.publish(Weights(0, 0, {}))
    assert board.first().version == 0 and board.newer(-1).version == 0 and board.newer(0) is None
    board.publish(Weights(1, 10, {}))
    assert board.newer(0).version == 1 and board.newer(1) is None


def _parts(overrides: list[str]):
    cfg = config.load(None, ["replay.min_size=64", "learner.batch_size=16", "worker.chunk_size=8",
                             "worker.envs_per_worker=2", *overrides])
    info = check_env(cfg.run.env_id)
    return cfg, info, make_store(cfg, info.encoder.dim, info.num_actions)


def test_a_worker_stops_at_max_pushes_in_flight_until_the_replay_takes_them():
    cfg, _, store = _parts(["worker.max_pushes_in_flight=2"])
    open_ = {"yes": False}
    replay = LocalActor(LocalReplay(store), {"add": lambda batch, worker: open_["yes"]})
    board, t = WeightsBoard(), LocalTransport()
    learner = Learner(cfg, 4, 2)
    board.publish(learner.publish())
    loop = WorkerLoop(EnvWorker(cfg, 0), replay, board, t, 2, budget=10_000)
    loop.start()
    steps = 0
    while loop.step():
        steps += 1
    assert len(loop.pushes) == 2 and store.inserted == 0 and steps >= 8  # 2 chunks of 8 from 2 envs
    open_["yes"] = True
    assert loop.step() and store.inserted == 16
    assert loop.worker.weights_version == board.version >= 0  # adopted the published weights first


@pytest.mark.parametrize("prefetch", [True, False])
def test_the_learner_samples_ahead_with_prefetch_and_sends_the_priorities_with_the_next_request(prefetch):
    cfg, info, store = _parts([f"learner.prefetch={str(prefetch).lower()}", "learner.batches_per_call=1",
                               "learner.compile=eager"])
    order: list[str] = []

    sampled, sent = [], []

    class Recording:
        def sample(self, k, priorities=None):
            order.append("sample" if priorities is None else "priorities+sample")
            if priorities is not None:
                sent.append(priorities)
                store.update_priorities(*priorities)
            sampled.append(store.sample(k))
            return sampled[-1]

        def update_priorities(self, *args):
            order.append("priorities")
            return store.update_priorities(*args)

    t = LocalTransport()
    worker = EnvWorker(cfg, 0)
    while store.inserted < 200:
        worker.step()
        for chunk in worker.take_chunks():
            store.add(chunk)
    replay = LocalActor(Recording(), {"sample": lambda k, *_: store.limiter.can_sample(k)})
    published: list[Weights] = []
    loop = LearnerLoop(Learner(cfg, info.encoder.dim, info.num_actions), [replay], t, 1, prefetch, published.append)
    assert loop.step() and loop.step()
    # one call per update: the first batch's priorities go with the request after the one already out (prefetch)
    expected = ["sample", "sample", "priorities+sample"] if prefetch else ["sample", "priorities+sample"]
    assert order == expected, order
    assert np.array_equal(sent[0][0], sampled[0].indices) and np.array_equal(sent[0][1], sampled[0].generations)
    assert sent[0][2].shape == sampled[0].indices.shape and np.all(sent[0][2] > 0)
    loop.flush()  # the second batch's, on their own: what a checkpoint of the replay must hold
    assert order[-1] == "priorities" and loop.priorities is None


def test_the_in_process_backend_runs_the_shared_loops():
    cfg = config.load(None, ["run.in_process=true", "replay.min_size=200", "worker.num_workers=2",
                             "run.total_env_steps=1000"])
    backend = InProcessBackend(cfg, check_env(cfg.run.env_id))
    assert all(isinstance(loop, WorkerLoop) for loop in backend.worker_loops)
    assert isinstance(backend.learner_loop, LearnerLoop)
    for _ in range(100):
        backend.advance()
        if all(loop.spent() for loop in backend.worker_loops):
            break
    snap = backend.poll()
    assert sum(s.env_steps for s in snap.workers) >= 1000 and snap.learner["updates"] > 0
    assert min(s.weights_version for s in snap.workers) >= 1  # the workers adopted published weights
    # One replay behind every loop, the backend's own, and what the learner trained on came through the
    # workers' pushes (whole chunks) into it.
    assert all(loop.replay.obj.store is backend.replay for loop in backend.worker_loops)
    assert [r.obj.store for r in backend.learner_loop.replays] == [backend.replay]
    assert backend.learner_loop.learner is backend.learner
    assert snap.replay["inserted"] > 0 and snap.replay["inserted"] % cfg.worker.chunk_size == 0
    assert snap.replay["sampled"] >= snap.learner["updates"] * cfg.learner.batch_size > 0


def test_the_local_replay_gates_adds_on_the_rate_limiter_and_takes_the_worker_index():
    cfg, _, store = _parts([])
    gate, t = local_replay(store), LocalTransport()
    worker = EnvWorker(cfg, 0)
    chunks = []
    while not chunks:
        worker.step()
        chunks = worker.take_chunks()
    store.limiter.can_insert = lambda: False  # the learner lags: inserts wait
    pending = t.call(gate, "add", chunks[0], 0)
    assert not t.done(pending) and store.inserted == 0
    del store.limiter.can_insert
    assert t.done(pending) and store.inserted == len(chunks[0])


def test_with_staleness_episode_each_env_adopts_new_weights_at_its_own_episode_end():
    """Before, all of a worker's envs switched when any one episode ended: three of four switched mid-episode."""
    import numpy as np

    from a2cper_dist.runtime.loops import adopts_at_episode_end

    cfg, _, store = _parts(["run.algo=reinforce", "baselines.staleness=episode", "worker.envs_per_worker=4",
                            "worker.chunk_size=1"])
    assert adopts_at_episode_end(cfg) and not adopts_at_episode_end(config.load(None, ["baselines.staleness=episode"]))
    board, t = WeightsBoard(), LocalTransport()
    board.publish(Learner(cfg, 4, 2).publish()._replace(version=0, updates=0))
    loop = WorkerLoop(EnvWorker(cfg, 0), LocalActor(LocalReplay(store)), board, t, 100, budget=10_000,
                      at_episode_end=True)
    loop.start()
    loop.step()
    board.publish(board.ref._replace(version=1, updates=5))
    versions, ended = [], []
    for _ in range(300):  # step 0 takes the answer in, step 1 offers it to the envs
        loop.step()
        versions.append(loop.worker.env_versions().copy())
        ended.append(loop.worker.just_ended.copy())
    v, e = np.array(versions), np.array(ended)
    switched = []
    for env in range(4):
        k = int(np.argmax(v[:, env] == 1))
        assert v[k, env] == 1 and (v[k:, env] == 1).all()  # switched once, for good
        if e[0, env]:
            assert k == 1  # its episode had just ended when the weights came: at once
        else:
            assert e[k, env] and not e[1:k, env].any()  # at the end of the episode it was in, not before
        switched.append(k)
    assert len(set(switched)) > 1  # each env at its own time
    assert loop.worker.weights_version == 1 and loop.worker.stats().weights_version == 1


def test_envs_acting_with_two_versions_sample_each_from_its_own():
    import numpy as np

    cfg, info, _ = _parts(["run.algo=reinforce", "baselines.staleness=episode", "worker.envs_per_worker=4"])
    w = EnvWorker(cfg, 0)
    first = Learner(cfg, info.encoder.dim, info.num_actions).publish()
    assert w.set_weights(first)
    rng = np.random.default_rng(7)
    assert first.acting is not None
    other = {k: (a + rng.normal(0, 0.5, a.shape)).astype(a.dtype) for k, a in first.acting.items()}
    w.just_ended[:] = [True, False, True, False]
    assert w.offer_at_episode_ends(Weights(5, 50, first.state, acting=other))
    v = first.version
    assert w.env_versions().tolist() == [5, v, 5, v] and w.weights_version == v  # the lag counts the oldest
    assert not w.offer_at_episode_ends(Weights(6, 60, first.state, acting=other))  # a third version waits
    _, mu = w._sample(w.obs)

    np.testing.assert_allclose(mu[[0, 2]], w.policy.probs(w.obs[[0, 2]]), rtol=1e-6)
    np.testing.assert_allclose(mu[[1, 3]], w.old_policy.probs(w.obs[[1, 3]]), rtol=1e-6)
    assert not np.allclose(w.policy.probs(w.obs), w.old_policy.probs(w.obs))  # the two really differ
    w.close()


def test_an_exception_in_the_replay_s_priority_update_fails_the_learner_loop():
    cfg, info, store = _parts(["learner.batches_per_call=1", "learner.compile=eager"])
    worker = EnvWorker(cfg, 0)
    while store.inserted < 200:
        worker.step()
        for chunk in worker.take_chunks():
            store.add(chunk)

    class BrokenPriorities:
        def sample(self, k, priorities=None):
            if priorities is not None:
                raise ValueError("priorities of the wrong shape")
            return store.sample(k)

    replay = LocalActor(BrokenPriorities(), {"sample": lambda k, *_: store.limiter.can_sample(k)})
    loop = LearnerLoop(Learner(cfg, info.encoder.dim, info.num_actions), [replay], LocalTransport(), 1, True,
                       lambda weights: None)
    with pytest.raises(ValueError, match="priorities of the wrong shape"):
        for _ in range(5):  # before: every update trained on, the error never read
            loop.step()
