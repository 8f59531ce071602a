"""One local Ray cluster for the whole integration tier, kept on loopback (127.0.0.2)."""

import pytest

NODE_IP = "127.0.0.2"


@pytest.fixture(scope="session")
def ray_cluster():
    ray = pytest.importorskip("ray")
    ray.init(address="local", _node_ip_address=NODE_IP, num_cpus=4, include_dashboard=False,
             logging_level="warning")
    try:
        yield ray
    finally:
        ray.shutdown()
