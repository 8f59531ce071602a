"""The run's one Prometheus endpoint, served by the driver from the snapshots it already polls.

Actors open no ports: the learner, replay and workers report to the driver
in their stats, and a custom collector turns the latest view into metric
families at scrape time, so a scrape costs the run nothing between scrapes.
"""

from __future__ import annotations

import errno
import threading
from collections.abc import Iterable
from typing import Any

from prometheus_client.core import CollectorRegistry, CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily
from prometheus_client.exposition import start_http_server
from prometheus_client.registry import Collector

from a2cper_dist.telemetry.histogram import RETURN_BUCKETS, UPDATE_SECONDS_BUCKETS, Histogram

# name: (kind, help). Counters are declared without their _total suffix (prometheus_client adds it).
DESCRIPTIONS: dict[str, tuple[str, str]] = {
    "a2cper_env_steps": ("counter", "Environment steps taken by all env workers (transitions, autoreset steps excluded)."),
    "a2cper_episodes": ("counter", "Training episodes finished by all env workers."),
    "a2cper_episode_return_recent_mean": ("gauge", "Mean return of the last 100 training episodes."),
    "a2cper_episode_return": ("histogram", "Returns of finished training episodes."),
    "a2cper_eval_return_mean": ("gauge", "Mean return of the latest greedy evaluation."),
    "a2cper_eval_return_std": ("gauge", "Standard deviation of the latest greedy evaluation's returns."),
    "a2cper_replay_size": ("gauge", "Transitions held by the replay."),
    "a2cper_replay_capacity": ("gauge", "Transitions the replay can hold."),
    "a2cper_replay_inserts": ("counter", "Transitions inserted into the replay."),
    "a2cper_replay_samples": ("counter", "Transitions sampled from the replay (batch size times batches)."),
    "a2cper_replay_priority_mass": ("gauge", "Sum of all priorities in the sum-tree."),
    "a2cper_replay_priority_max": ("gauge", "Largest priority the replay holds now (new transitions enter at it)."),
    "a2cper_importance_weight_mean": ("gauge", "Mean importance weight of the learner's latest batches."),
    "a2cper_rate_limiter_waits": ("counter", "Requests that had to wait for the samples-per-insert rate limiter."),
    "a2cper_learner_updates": ("counter", "Gradient updates done by the learner."),
    "a2cper_learner_update_duration_seconds": ("histogram", "Wall time of one learner update."),
    "a2cper_actor_loss": ("gauge", "Actor loss of the learner's latest updates."),
    "a2cper_critic_loss": ("gauge", "Critic loss of the learner's latest updates."),
    "a2cper_policy_entropy": ("gauge", "Mean policy entropy (nats) on the learner's latest batches."),
    "a2cper_weights_version": ("gauge", "Version of the newest published actor weights."),
    "a2cper_policy_lag_updates": ("gauge", "Learner updates since the weights a worker acts with were published."),
    "a2cper_worker_restarts": ("counter", "Times an env worker actor was restarted."),
    "a2cper_rejected_transitions": ("counter", "Transitions dropped for a NaN or infinite observation or reward."),
    "a2cper_learner_skipped_updates": ("counter", "Updates skipped, never applied, for a non-finite loss or gradient."),
    "a2cper_env_steps_per_second": ("gauge", "Env steps per second over the last few seconds."),
    "a2cper_updates_per_second": ("gauge", "Learner updates per second over the last few seconds."),
}


class RunMetrics(Collector):
    """The latest view of the run, filled by the driver, read by Prometheus scrapes."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._values: dict[str, Any] = {}
        self.episode_returns = Histogram(RETURN_BUCKETS)

    def observe_returns(self, returns: list[float]) -> None:
        if returns:
            with self._lock:
                self.episode_returns.observe(returns)

    def set(self, **values: Any) -> None:
        with self._lock:
            self._values.update(values)

    def collect(self) -> Iterable[Any]:
        with self._lock:
            v = dict(self._values)
            returns = Histogram.from_dict(self.episode_returns.to_dict())
        for name, (kind, doc) in DESCRIPTIONS.items():
            if kind == "histogram":
                hist = returns if name == "a2cper_episode_return" else v.get("update_seconds")
                if hist is None:
                    hist = Histogram(UPDATE_SECONDS_BUCKETS)
                yield HistogramMetricFamily(name, doc, buckets=hist.cumulative(), sum_value=hist.sum)
                continue
            value = v.get(name)
            if value is None:
                continue
            family_cls = CounterMetricFamily if kind == "counter" else GaugeMetricFamily
            if isinstance(value, tuple):  # (label name, {label value: number})
                label, per_label = value
                family = family_cls(name, doc, labels=[label])
                for key, x in per_label.items():
                    family.add_metric([str(key)], float(x))
            else:
                family = family_cls(name, doc, value=float(value))
            yield family


class MetricsServer:
    """Serves ``RunMetrics`` at ``http://host:port/metrics`` from a daemon thread.

    With ``spare_ports`` > 0, a port in use is skipped for the next one (so
    several runs on one machine can keep the default); otherwise it is an error.
    """

    def __init__(self, metrics: RunMetrics, host: str, port: int, spare_ports: int = 0) -> None:
        self.registry = CollectorRegistry(auto_describe=False)
        self.registry.register(metrics)
        for candidate in range(port, port + spare_ports + 1):
            try:
                self.server, self.thread = start_http_server(candidate, addr=host, registry=self.registry)
                break
            except OSError as exc:
                if exc.errno != errno.EADDRINUSE or candidate == port + spare_ports:
                    raise
        self.host, self.port = host, self.server.server_port

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
