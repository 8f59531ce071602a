"""What a running embedded cluster listens on, with the default node IP 127.0.0.2.

Ray's C++ servers (the GCS, the raylet's node and object managers, every worker's and the
driver's core-worker server) bind to all interfaces unless the node IP is exactly 127.0.0.1
(``listen_to_localhost_only = node_ip == "127.0.0.1"``), and ``ray.init`` turns 127.0.0.1 into
the machine's network address (``resolve_ip_for_localhost``), so no ``ray.init`` option keeps
them on loopback; the dashboard agent's gRPC and metrics ports follow the same rule
(``is_localhost``). What this run controls stays on loopback: its metrics endpoint (127.0.0.1)
and the runtime-env agent (the node IP); the dashboard is off. Ray's token authentication
(on by default for a ``ray.init`` cluster) is what guards the rest: the GCS refuses a client
without the cluster's token, on every address. docs/guarantees.md says so.
"""

import ipaddress
import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.integration.cluster import free_port

pytestmark = pytest.mark.ray
psutil = pytest.importorskip("psutil")

REPO = Path(__file__).resolve().parents[2]
RAY_PROCESSES = ("gcs_server", "raylet", "ray::", "python")  # "python": the driver's own core-worker server


def loopback(ip: str) -> bool:
    return ipaddress.ip_address(ip.split("%")[0]).is_loopback


def tree(pid: int) -> dict[int, psutil.Process]:
    root = psutil.Process(pid)
    return {p.pid: p for p in [root, *root.children(recursive=True)]}


def listening(pids: dict[int, psutil.Process]) -> list[tuple[str, int, str]]:
    """(address, port, process name) of each listening TCP socket of ``pids``."""
    out = []
    for c in psutil.net_connections(kind="tcp"):
        if c.status == psutil.CONN_LISTEN and c.pid in pids:
            try:
                name = pids[c.pid].name()
            except psutil.NoSuchProcess:
                continue
            out.append((c.laddr.ip, c.laddr.port, name))
    return out


def wait_for(what, predicate, timeout_s):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(1)
    pytest.fail(f"timed out waiting for {what}")


def test_an_embedded_cluster_keeps_its_own_ports_on_loopback_and_rays_behind_its_token(tmp_path):
    grpc = pytest.importorskip("grpc")
    from ray.core.generated import gcs_service_pb2, gcs_service_pb2_grpc

    metrics_port = free_port()
    log = open(tmp_path / "launch.log", "w")
    run = subprocess.Popen([sys.executable, "-m", "a2cper_dist.launch", "--workers", "1", "--total-env-steps",
                            "1000000", "--no-early-stop", "--metrics-port", str(metrics_port), "--run-dir",
                            str(tmp_path / "run"), "--set", "eval.every_env_steps=500000"],
                           cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"}, stdout=log,
                           stderr=subprocess.STDOUT)
    try:
        def started():
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=2) as r:
                    body = r.read().decode()
            except OSError:
                return None
            names = [p.name() for p in tree(run.pid).values()]
            return any(n.startswith("ray::EnvWorker") for n in names) and "a2cper_env_steps_total" in body

        wait_for("the run to step its env with a worker actor", started, 240)
        time.sleep(3)  # the agents' ports are opened by then; let any late one come up
        sockets = listening(tree(run.pid))
        ours = [s for s in sockets if s[1] == metrics_port]
        assert ours and all(ip == "127.0.0.1" for ip, _, _ in ours), ours  # the run's endpoint: loopback only
        assert not [s for s in sockets if s[1] == 8265], sockets  # no dashboard
        beyond = [s for s in sockets if not loopback(s[0])]
        assert all(name.startswith(RAY_PROCESSES) for _, _, name in beyond), beyond  # nothing of the package's
        env_agent = [s for s in sockets if s[2] == "ray::RuntimeEnvAgent"]
        assert env_agent and all(ip == "127.0.0.2" for ip, _, _ in env_agent), env_agent
        gcs = [port for ip, port, name in sockets if name == "gcs_server"]
        assert gcs, sockets
        outside = next(a.address for addrs in psutil.net_if_addrs().values() for a in addrs
                       if a.family.name == "AF_INET" and not loopback(a.address))
        for host in ("127.0.0.2", outside):  # reachable beyond loopback, but not without the cluster's token
            stub = gcs_service_pb2_grpc.NodeInfoGcsServiceStub(grpc.insecure_channel(f"{host}:{gcs[0]}"))
            with pytest.raises(grpc.RpcError) as refused:
                stub.GetAllNodeInfo(gcs_service_pb2.GetAllNodeInfoRequest(), timeout=10)
            assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED, (host, refused.value)
        print("listening:", sorted(sockets))
    finally:
        run.send_signal(signal.SIGTERM)
        try:
            run.wait(timeout=120)
        except subprocess.TimeoutExpired:
            run.kill()
            run.wait()
        log.close()
    assert run.returncode == 143, (tmp_path / "launch.log").read_text()[-3000:]
