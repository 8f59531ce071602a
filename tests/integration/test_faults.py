"""Faults caused for real on the shared cluster: a SIGKILLed env worker comes back and training goes on."""

import json
import os
import signal

import pytest

from a2cper_dist import config
from a2cper_dist.runtime.driver import Driver
from a2cper_dist.runtime.envs import check_env

pytestmark = pytest.mark.ray


def killer(ray, kills: list[int], times: int, steps_apart: int = 0):
    """An on_poll hook that SIGKILLs each incarnation of worker 0 once, ``times`` in all (its pids go in
    ``kills``), each after worker 0 has taken ``steps_apart`` more env steps."""

    def kill_worker_zero(backend, snap):
        n = len(kills)
        if n < times and snap.restarts[0] == n and snap.workers[0].env_steps > steps_apart * (n + 1):
            try:
                pid = ray.get(backend.workers[0].pid.remote(), timeout=10)
            except ray.exceptions.RayActorError:
                return
            if pid not in kills:
                os.kill(pid, signal.SIGKILL)
                kills.append(pid)

    return kill_worker_zero


def test_killed_worker_restarts_with_the_latest_weights(ray_cluster, tmp_path):
    ray = ray_cluster
    cfg = config.load(None, ["run.total_env_steps=5000", "run.early_stop=false", "eval.every_env_steps=2500",
                             "eval.episodes=2", "replay.min_size=500", "worker.num_workers=2"])
    killed: dict = {}
    lines: list[str] = []

    def kill_once(backend, snap):
        env_steps = sum(s.env_steps for s in snap.workers)
        if not killed and env_steps > 1500:
            pid = ray.get(backend.workers[0].pid.remote(), timeout=30)
            os.kill(pid, signal.SIGKILL)
            killed.update(pid=pid, env_steps=env_steps, updates=snap.learner["updates"])
        if killed and snap.restarts[0] == 1 and "after" not in killed:
            killed["after"] = snap.workers[0]
            killed["new_pid"] = ray.get(backend.workers[0].pid.remote(), timeout=30)

    summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lines.append, on_poll=kill_once).run()
    assert killed, "the kill never happened"
    assert summary["worker_restarts"] == 1 and summary["workers_alive"] == 2
    assert killed["new_pid"] != killed["pid"]
    # The new incarnation fetched published weights, not its own random init.
    assert killed["after"].weights_version >= 1
    assert summary["env_steps"] >= 5000 and summary["updates"] > killed["updates"]
    assert any("restarts [1, 0]" in line for line in lines), lines


def test_workers_sharing_a_killed_process_restart_together_and_the_run_ends(ray_cluster, tmp_path):
    """worker.workers_per_process=2: 3 workers in 2 processes; SIGKILL the first: workers 0 and 1 each count one
    restart, both step again with published weights, and worker 2 (its own process) goes on untouched."""
    ray = ray_cluster
    cfg = config.load(None, ["run.total_env_steps=6000", "run.early_stop=false", "eval.every_env_steps=100000",
                             "eval.episodes=2", "replay.min_size=500", "worker.num_workers=3",
                             "worker.workers_per_process=2"])
    seen: dict = {}

    def kill_shared(backend, snap):
        if "pids" not in seen:
            seen["pids"] = ray.get([w.pid.remote() for w in backend.workers], timeout=30)
        if "killed" not in seen and sum(s.env_steps for s in snap.workers) > 1500:
            os.kill(seen["pids"][0], signal.SIGKILL)
            seen["killed"] = [s.env_steps for s in snap.workers]
        if "killed" in seen and snap.restarts[:2] == [1, 1] and "after" not in seen:
            seen["after"] = list(snap.workers)

    summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lambda line: None, on_poll=kill_shared).run()
    pids = seen["pids"]
    assert pids[0] == pids[1] != pids[2]  # two processes for three workers
    assert "after" in seen, "the shared process's workers never both restarted"
    assert summary["worker_restarts"] == 2 and summary["workers_alive"] == 3 and summary["env_steps"] >= 6000
    assert all(s.weights_version >= 1 for s in seen["after"][:2])  # the new incarnations adopted published weights
    workers = json.loads((tmp_path / "summary.json").read_text())
    assert workers["status"] in {"solved", "budget spent"}


def test_worker_that_keeps_dying_is_retired_and_the_run_stops_below_min_workers(ray_cluster, tmp_path):
    from a2cper_dist.runtime.backends import BackendError

    ray = ray_cluster
    cfg = config.load(None, ["run.total_env_steps=200000", "eval.every_env_steps=100000", "replay.min_size=500",
                             "worker.num_workers=2", "worker.max_restarts=1", "worker.min_workers=2",
                             "worker.unhealthy_after_s=3"])
    kills: list[int] = []
    kill_worker_zero = killer(ray, kills, times=2)

    with pytest.raises(BackendError, match="fewer than worker.min_workers=2"):
        Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lambda line: None, on_poll=kill_worker_zero).run()
    assert len(kills) == 2
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed"


def test_a_retired_worker_leaves_its_budget_to_the_others_and_the_run_ends(ray_cluster, tmp_path):
    """Early stop off: only the budget ends this run, and worker 0 dies for good half way through its share."""
    ray = ray_cluster
    cfg = config.load(None, ["run.total_env_steps=6000", "run.early_stop=false", "eval.every_env_steps=100000",
                             "eval.episodes=2", "replay.min_size=500", "worker.num_workers=2",
                             "worker.max_restarts=1", "worker.min_workers=1", "worker.unhealthy_after_s=3"])
    kills: list[int] = []
    lines: list[str] = []
    kill_worker_zero = killer(ray, kills, times=2, steps_apart=300)

    summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lines.append, on_poll=kill_worker_zero).run()
    assert len(kills) == 2
    assert summary["status"] in {"solved", "budget spent"}  # early stop is off: solved or not, the budget ends it
    assert summary["workers_alive"] == 1 and summary["worker_restarts"] == 1
    assert summary["env_steps"] >= 6000
    (retired,) = [line for line in lines if "worker 0 retired" in line]
    assert "ActorDiedError" in retired and "unspent env steps go to the 1 live worker(s)" in retired


def test_a_hung_worker_is_restarted_and_the_run_ends(ray_cluster, tmp_path):
    """SIGSTOP: the worker stops answering; after unhealthy_after_s it is reported, killed and re-created,
    and the run ends on its budget with early stop off (before, it waited for the stopped worker's share)."""
    ray = ray_cluster
    cfg = config.load(None, ["run.total_env_steps=6000", "run.early_stop=false", "eval.every_env_steps=100000",
                             "eval.episodes=2", "replay.min_size=500", "worker.num_workers=2",
                             "worker.unhealthy_after_s=2"])
    seen: dict = {}
    lines: list[str] = []

    def stop_worker_zero(backend, snap):
        env_steps = sum(s.env_steps for s in snap.workers)
        if "pid" not in seen and env_steps > 1000:
            seen["pid"] = ray.get(backend.workers[0].pid.remote(), timeout=30)
            os.kill(seen["pid"], signal.SIGSTOP)
            seen["updates_at_stop"] = snap.learner["updates"]
        if snap.unhealthy and "unhealthy" not in seen:
            seen["unhealthy"] = list(snap.unhealthy)
            seen["worker0_steps"] = snap.workers[0].env_steps
        if snap.restarts[0] and "new_pid" not in seen:
            seen["new_pid"] = ray.get(backend.workers[0].pid.remote(), timeout=30)

    try:
        summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lines.append,
                         on_poll=stop_worker_zero).run()
    finally:
        if "pid" in seen:
            try:
                os.kill(seen["pid"], signal.SIGCONT)
            except ProcessLookupError:
                pass
    assert seen.get("unhealthy") == [0], seen
    assert seen["new_pid"] != seen["pid"]
    assert summary["status"] in {"solved", "budget spent"} and summary["worker_restarts"] == 1
    assert summary["workers_alive"] == 2
    assert summary["env_steps"] >= 6000 and summary["updates"] > seen["updates_at_stop"]
    assert any("worker 0 not answering for" in line and "restarting it" in line for line in lines), lines


def test_a_retired_worker_that_still_runs_is_killed_and_the_run_ends_on_the_live_one(ray_cluster, tmp_path):
    """A worker retired while its process still runs (a partition that outlasted the retire timeout, then
    healed) must not step on: its share went to the live worker. Its actor is killed for good."""
    ray = ray_cluster
    cfg = config.load(None, ["run.total_env_steps=5000", "run.early_stop=false", "eval.every_env_steps=100000",
                             "eval.episodes=2", "replay.min_size=500", "worker.num_workers=2",
                             "worker.min_workers=1", "checkpoint.every_seconds=0"])
    seen: dict = {}

    def retire_worker_zero(backend, snap):
        if "pid" not in seen and sum(s.env_steps for s in snap.workers) > 1000:
            seen["pid"] = ray.get(backend.workers[0].pid.remote(), timeout=30)
            backend.supervisor.failed(0, "ActorUnavailableError (test: cut off too long)", dead=True)
        elif "pid" in seen and "gone_after_polls" not in seen:
            seen["polls"] = seen.get("polls", 0) + 1
            try:
                os.kill(seen["pid"], 0)
            except ProcessLookupError:
                seen["gone_after_polls"] = seen["polls"]

    summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lambda line: None,
                     on_poll=retire_worker_zero).run()
    assert "pid" in seen
    assert "gone_after_polls" in seen, f"the retired worker's process still ran after {seen.get('polls')} polls"
    assert summary["workers_alive"] == 1 and summary["worker_restarts"] == 0 and summary["env_steps"] >= 5000


def test_a_restarted_dqn_worker_goes_on_with_the_run_s_epsilon_schedule(ray_cluster, tmp_path):
    """Ray re-creates a killed worker with its first arguments (the segment's start, 0 here): it must take its
    epsilon from the run's env steps, or a worker restarted late explores at random."""
    ray = ray_cluster
    cfg = config.load(None, ["run.algo=dqn", "run.total_env_steps=6000", "run.early_stop=false",
                             "eval.every_env_steps=100000", "eval.episodes=2", "replay.min_size=500",
                             "worker.num_workers=2", "checkpoint.every_seconds=0"])
    seen: dict = {}

    def kill_late(backend, snap):
        if "pid" not in seen and sum(s.env_steps for s in snap.workers) > 3000:
            seen["pid"] = ray.get(backend.workers[0].pid.remote(), timeout=30)
            os.kill(seen["pid"], signal.SIGKILL)
            seen.update(run_steps=sum(s.env_steps for s in snap.workers), worker0=snap.workers[0].env_steps)
        elif "pid" in seen and "schedule" not in seen and snap.restarts[0] == 1 \
                and snap.workers[0].env_steps > seen["worker0"]:  # the new incarnation has stepped
            try:
                seen["schedule"] = ray.get(backend.workers[0].schedule_env_steps.remote(), timeout=30)
            except ray.exceptions.RayActorError:
                pass

    summary = Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lambda line: None, on_poll=kill_late).run()
    assert summary["worker_restarts"] == 1 and "schedule" in seen, seen
    assert seen["schedule"] >= seen["run_steps"], seen  # before: about 2 x its own few steps since the restart
