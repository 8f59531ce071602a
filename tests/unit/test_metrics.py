"""The metrics endpoint: names, conventions, labels, histograms, and the port fallback."""

import socket
import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families

from a2cper_dist.telemetry.histogram import Histogram
from a2cper_dist.telemetry.metrics import DESCRIPTIONS, MetricsServer, RunMetrics


def scrape(server: MetricsServer) -> dict:
    with urllib.request.urlopen(f"http://{server.host}:{server.port}/metrics", timeout=5) as r:
        text = r.read().decode()
    return {f.name: f for f in text_string_to_metric_families(text)}


@pytest.fixture
def server():
    metrics = RunMetrics()
    srv = MetricsServer(metrics, "127.0.0.1", 0)
    yield metrics, srv
    srv.close()


def test_names_follow_prometheus_conventions():
    for name, (_kind, doc) in DESCRIPTIONS.items():
        assert name.startswith("a2cper_") and doc
        assert not name.endswith("_total"), "counters are declared without _total; the client adds it"
        if "duration" in name:
            assert name.endswith("_seconds")


def test_scrape_carries_values_labels_and_histograms(server):
    metrics, srv = server
    h = Histogram((0.001, 0.01))
    h.observe([0.0005, 0.005, 0.005, 0.5])
    metrics.set(a2cper_env_steps=1234, a2cper_replay_size=77, update_seconds=h,
                a2cper_policy_lag_updates=("worker", {"0": 3, "1": 5}),
                a2cper_rate_limiter_waits=("side", {"insert": 2, "sample": 0}))
    metrics.observe_returns([10.0, 20.0, 600.0])
    families = scrape(srv)
    steps = families["a2cper_env_steps"]
    assert steps.type == "counter" and steps.samples[0].name == "a2cper_env_steps_total"
    assert steps.samples[0].value == 1234
    assert families["a2cper_replay_size"].samples[0].value == 77
    lag = {s.labels["worker"]: s.value for s in families["a2cper_policy_lag_updates"].samples}
    assert lag == {"0": 3, "1": 5}
    upd = {(s.name, s.labels.get("le")): s.value for s in families["a2cper_learner_update_duration_seconds"].samples}
    assert upd[("a2cper_learner_update_duration_seconds_bucket", "0.001")] == 1
    assert upd[("a2cper_learner_update_duration_seconds_bucket", "0.01")] == 3
    assert upd[("a2cper_learner_update_duration_seconds_bucket", "+Inf")] == 4
    assert upd[("a2cper_learner_update_duration_seconds_count", None)] == 4
    ret = {s.labels.get("le"): s.value for s in families["a2cper_episode_return"].samples}
    assert ret["25.0"] == 2 and ret["500.0"] == 2 and ret["+Inf"] == 3
    assert "a2cper_eval_return_mean" not in families  # nothing set yet: no made-up zero


def test_busy_port_falls_back_only_when_allowed():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(OSError):
            MetricsServer(RunMetrics(), "127.0.0.1", port)
        srv = MetricsServer(RunMetrics(), "127.0.0.1", port, spare_ports=5)
        try:
            assert port < srv.port <= port + 5
        finally:
            srv.close()
