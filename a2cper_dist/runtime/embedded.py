"""The run's own embedded Ray: started once, as early as the launch can, and owned by the run's backend.

Torch-free on purpose: ``launch`` starts Ray before it imports the driver (and torch), so Ray's
processes boot while the driver imports. The backend that finds Ray started here owns it (shuts
it down at the end); a Ray that someone else started (a test, a notebook) it only uses.
"""

from __future__ import annotations

import math
import os
from typing import Any

from a2cper_dist.config import Config

RAY_INIT_OPTIONS: dict[str, Any] = {"include_dashboard": False}
"""What the embedded Ray leaves off (a run serves its own metrics and needs no dashboard); ``bench.startup``
starts its bare-Ray reference with the same options."""

_started_here = False


def startup_concurrency(cfg: Config) -> int | None:
    """``worker.startup_concurrency`` for the embedded Ray, or None for Ray's default (the core count). On the
    2-core machine, starting all at once was no faster: each worker's start is CPU (its imports), not waiting."""
    return cfg.worker.startup_concurrency or None


def start(cfg: Config, node_ip: str) -> None:
    """``ray.init`` of an embedded single-node Ray with CPUs enough for every actor of ``cfg``."""
    global _started_here
    import ray

    res = cfg.resources
    need = res.learner_cpus + cfg.replay.shards * res.replay_cpus + cfg.worker.num_workers * res.worker_cpus
    concurrency = startup_concurrency(cfg)
    ray.init(address="local", _node_ip_address=node_ip, num_cpus=max(os.cpu_count() or 1, math.ceil(need)),
             logging_level="warning", log_to_driver=True,  # type: ignore[arg-type]  # Ray's stub: int only
             _system_config=None if concurrency is None else {"worker_maximum_startup_concurrency": concurrency},
             **RAY_INIT_OPTIONS)
    _started_here = True


def claim() -> bool:
    """True once after ``start``, while that Ray still runs: the caller owns it from then on."""
    global _started_here
    import ray

    owned, _started_here = _started_here and ray.is_initialized(), False
    return owned
