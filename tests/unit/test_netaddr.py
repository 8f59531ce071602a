"""The embedded Ray's default node IP, and its fallback where 127.0.0.2 is not on the loopback."""

from typing import ClassVar

import pytest

from a2cper_dist import launch
from a2cper_dist.runtime import netaddr


def test_can_bind_the_loopback():
    assert netaddr.can_bind("127.0.0.1")


def test_an_address_the_kernel_refuses_to_bind_is_not_bindable(monkeypatch):
    """Whatever the machine (``ip_nonlocal_bind`` lets any address bind): a refused bind is False."""
    import errno
    import socket

    class Refusing(socket.socket):
        def bind(self, address):
            raise OSError(errno.EADDRNOTAVAIL, "Cannot assign requested address")

    monkeypatch.setattr(netaddr.socket, "socket", Refusing)
    assert not netaddr.can_bind("127.0.0.2")


def test_a_foreign_address_does_not_bind_where_the_kernel_binds_only_local_ones():
    from pathlib import Path

    sysctl = Path("/proc/sys/net/ipv4/ip_nonlocal_bind")
    if not sysctl.is_file() or sysctl.read_text().strip() != "0":
        pytest.skip("ip_nonlocal_bind is on (or not Linux): any address binds here")
    assert not netaddr.can_bind("192.0.2.1")  # TEST-NET-1: routed to no interface of a test machine


def test_the_default_is_127_0_0_2_when_it_binds(monkeypatch):
    monkeypatch.setattr(netaddr, "can_bind", lambda host: True)
    lines = []
    assert netaddr.node_ip(None, embedded=True, echo=lines.append) == "127.0.0.2"
    assert lines == []


def test_the_default_falls_back_to_127_0_0_1_and_says_so_once(monkeypatch):
    tried = []
    monkeypatch.setattr(netaddr, "can_bind", lambda host: tried.append(host) or False)
    lines = []
    assert netaddr.node_ip(None, embedded=True, echo=lines.append) == "127.0.0.1"
    assert tried == ["127.0.0.2"]
    assert len(lines) == 1 and "127.0.0.2" in lines[0] and "127.0.0.1" in lines[0]


@pytest.mark.parametrize("explicit, embedded, expected", [
    ("127.0.0.2", True, "127.0.0.2"),  # given explicitly: used as given, never checked
    ("10.1.2.3", True, "10.1.2.3"),
    (None, False, "127.0.0.2"),  # --address or --in-process: no embedded Ray to start
])
def test_no_fallback_for_an_explicit_ip_or_without_an_embedded_ray(monkeypatch, explicit, embedded, expected):
    monkeypatch.setattr(netaddr, "can_bind", lambda host: pytest.fail("checked"))
    lines = []
    assert netaddr.node_ip(explicit, embedded, echo=lines.append) == expected
    assert lines == []


def test_launch_leaves_the_default_to_the_check_and_help_explains_it():
    parser = launch.build_parser()
    assert parser.parse_args([]).node_ip is None
    assert parser.parse_args(["--node-ip", "127.0.0.2"]).node_ip == "127.0.0.2"
    text = " ".join(parser.format_help().split())
    assert "127.0.0.2" in text and "127.0.0.1" in text and "macOS" in text


class FakeDriver:
    """Records what ``launch.main`` hands the driver, and runs nothing."""

    seen: ClassVar[dict] = {}

    def __init__(self, cfg, info, run_dir, **kwargs):
        FakeDriver.seen.clear()
        FakeDriver.seen.update(kwargs)

    def run(self):
        return {"solved": False, "env_steps": 0, "wall_seconds": 0.0, "eval_return_mean": None}


@pytest.mark.parametrize("argv, binds, expected", [
    ([], False, "127.0.0.1"),
    ([], True, "127.0.0.2"),
    (["--node-ip", "127.0.0.2"], False, "127.0.0.2"),
    (["--in-process"], False, "127.0.0.2"),
])
def test_launch_hands_the_driver_the_checked_node_ip(monkeypatch, tmp_path, capsys, argv, binds, expected):
    from a2cper_dist.runtime import driver

    monkeypatch.setattr(driver, "Driver", FakeDriver)
    monkeypatch.setattr(netaddr, "can_bind", lambda host: binds)
    monkeypatch.setattr(launch, "start_ray_early", lambda args: None)  # the fake driver would never shut it down
    assert launch.main([*argv, "--run-dir", str(tmp_path / "run"), "--metrics-port", "0"]) == 0
    assert FakeDriver.seen["node_ip"] == expected
    assert ("uses 127.0.0.1" in capsys.readouterr().out) == (expected == "127.0.0.1")
