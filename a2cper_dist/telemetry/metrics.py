"""The run's one Prometheus endpoint, served by the driver from the snapshots it already polls.

Actors open no ports: the learner, replay and workers report to the driver
in their stats, and a custom collector turns the latest view into metric
families at scrape time, so a scrape costs the run nothing between scrapes.
"""

from __future__ import annotations

import collections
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
    "a2cper_env_steps": ("counter",
                         "Environment steps taken by all env workers (transitions, autoreset steps excluded)."),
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
    "a2cper_worker_env_steps_per_second": ("gauge", "Env steps per second of each worker over the last few seconds."),
    "a2cper_worker_weights_adoption_lag_seconds": (
        "gauge", "Per worker: seconds from the publication of the weights it adopted last to its acting with them."),
    "a2cper_weights_adoption_lag_seconds": (
        "histogram", "Seconds from a weights publication to its adoption by a worker, over all workers."),
}

ADOPTION_LAG_BUCKETS = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)
RATE_WINDOW_S = 5.0


class PerWorker:
    """Each worker's env steps/s over the last ``window_s`` and its adoption lags, from the driver's polls.

    ``observe`` takes the workers' stats of one poll (``EpisodeStats``: ``env_steps`` and ``adoptions``); an
    adoption is counted once even when a poll shows a worker's previous answer again (versions only grow).
    The first weights a worker adopts are left out: they were published before it started.
    """

    def __init__(self, window_s: float = RATE_WINDOW_S) -> None:
        self.window_s = window_s
        self.window: collections.deque[tuple[float, list[int]]] = collections.deque()
        self.seen: dict[int, int] = {}
        self.lag: dict[int, float] = {}
        self.lags = Histogram(ADOPTION_LAG_BUCKETS)

    def observe(self, workers: list[Any], now: float) -> None:
        self.window.append((now, [int(s.env_steps) for s in workers]))
        while len(self.window) > 2 and now - self.window[0][0] > self.window_s:
            self.window.popleft()
        for i, s in enumerate(workers):
            for version, lag in s.adoptions:
                if version > self.seen.get(i, -1):
                    if i in self.seen:
                        self.lag[i] = lag
                        self.lags.observe(lag)
                    self.seen[i] = version

    def env_steps_per_second(self) -> dict[str, float]:
        if len(self.window) < 2:
            return {}
        (t0, first), (t1, last) = self.window[0], self.window[-1]
        dt = max(t1 - t0, 1e-9)
        return {str(i): (b - a) / dt for i, (a, b) in enumerate(zip(first, last))}

    def adoption_lag(self) -> dict[str, float]:
        return {str(i): lag for i, lag in sorted(self.lag.items())}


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
                fed = {"a2cper_episode_return": returns,
                       "a2cper_weights_adoption_lag_seconds": v.get("adoption_lags", Histogram(ADOPTION_LAG_BUCKETS))}
                hist = fed[name] if name in fed else v.get("update_seconds")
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
