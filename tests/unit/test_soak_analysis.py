"""bench.soak's verdict: growth after the buffer is full, per process, on RSS and USS; the learner heap summary."""

from __future__ import annotations

from bench.soak import analyse


def samples(learner_growth_mb: float, n: int = 10, full_at: int = 3) -> list[dict]:
    out = []
    for i in range(n):
        after = max(0, i - full_at)
        learner = 400.0 + learner_growth_mb * after / (n - 1 - full_at)
        mem = {"driver": 300.0 + (i % 2), "learner": learner}
        out.append({"t": 10.0 * i, "replay_size": min(4000, 1000 * (i + 1)), "replay_capacity": 4000,
                    "rss_mb": mem, "uss_mb": {k: v - 100 for k, v in mem.items()}, "object_store": None,
                    "learner_heap_mb": {"in_use": 120.0, "free": 5.0 + after, "arena": 125.0 + after,
                                        "mmapped": 20.0}})
    return out


def test_flat_run_is_flat() -> None:
    result = analyse(samples(learner_growth_mb=20))
    assert result["buffer_full_at_s"] == 30.0
    assert result["verdict"] == "flat" and result["verdict_uss"] == "flat"


def test_learner_growing_past_the_tolerance_is_growing() -> None:
    result = analyse(samples(learner_growth_mb=120))
    assert result["verdict"] == "growing" and result["verdict_uss"] == "growing"
    rows = {r["process"]: r for r in result["processes"]}
    assert rows["driver"]["flat"] and not rows["learner"]["flat"]
    assert rows["learner"]["growth_mb"] == 120.0


def test_heap_summary_from_buffer_full_to_the_end() -> None:
    h = analyse(samples(learner_growth_mb=0))["learner_heap_mb"]
    assert h["at_full"]["free"] == 5.0 and h["end"]["free"] == 11.0 and h["peak_free"] == 11.0


def test_no_verdict_before_the_buffer_is_full() -> None:
    s = samples(learner_growth_mb=0)
    for row in s:
        row["replay_size"] = 100
    result = analyse(s)
    assert result["verdict"] is None and result["buffer_full_at_s"] is None
