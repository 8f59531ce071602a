"""The embedded Ray started early by ``launch``: for fresh embedded runs only, never for input the checks refuse."""

from __future__ import annotations

import pytest

from a2cper_dist import launch
from a2cper_dist.runtime import embedded


@pytest.fixture
def starts(monkeypatch: pytest.MonkeyPatch) -> list[tuple]:
    calls: list[tuple] = []
    monkeypatch.setattr(embedded, "start", lambda cfg, node_ip: calls.append((cfg, node_ip)))
    monkeypatch.delenv("A2CPER_EARLY_RAY", raising=False)
    return calls


def test_a_fresh_embedded_run_starts_ray_before_the_imports(starts: list[tuple]) -> None:
    launch.start_ray_early(launch.build_parser().parse_args(["--workers", "3", "--node-ip", "127.0.0.2"]))
    assert len(starts) == 1
    cfg, node_ip = starts[0]
    assert cfg.worker.num_workers == 3 and node_ip == "127.0.0.2"


@pytest.mark.parametrize("args", [
    ["--resume", "/nonexistent/run"],
    ["--address", "127.0.0.2:6379"],
    ["--in-process"],
    ["--set", "learner.gamma=1.5"],
    ["--env", "NoSuchEnv-v9"],
    ["--config", "/nonexistent/file.yaml"],
])
def test_no_early_ray_for_a_resume_a_cluster_in_process_or_bad_input(starts: list[tuple], args: list[str]) -> None:
    launch.start_ray_early(launch.build_parser().parse_args(args))
    assert starts == []


def test_the_switch_turns_it_off(starts: list[tuple], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("A2CPER_EARLY_RAY", "0")
    launch.start_ray_early(launch.build_parser().parse_args([]))
    assert starts == []


def test_a_start_is_claimed_once_and_only_while_ray_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    import ray

    monkeypatch.setattr(embedded, "_started_here", True)
    monkeypatch.setattr(ray, "is_initialized", lambda: True)
    assert embedded.claim() is True
    assert embedded.claim() is False  # the backend that claimed it owns it; nobody else does
    monkeypatch.setattr(embedded, "_started_here", True)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)  # shut down meanwhile
    assert embedded.claim() is False
