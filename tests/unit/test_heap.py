"""heap: a fixed mmap threshold really keeps large buffers out of the heap; the learner applies it;
stats() sees blocks in use and free.

Each case runs in a fresh interpreter: malloc's settings are per process, and glibc's dynamic
threshold depends on what the process has freed before.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from a2cper_dist.telemetry import heap

pytestmark = pytest.mark.skipif(heap.stats() is None, reason="needs glibc (mallopt, mallinfo2)")

MB = 1024 * 1024
SCRIPT = """
import json, sys
from a2cper_dist.telemetry import heap
mode = sys.argv[1]
if mode == "fixed":
    assert heap.fix_mmap_threshold(1024 * 1024)
elif mode == "zero":
    assert not heap.fix_mmap_threshold(0)
elif mode.startswith("learner"):
    from a2cper_dist.config import load
    from a2cper_dist.runtime.learner import Learner
    Learner(load(None, [f"learner.malloc_mmap_threshold={mode.split('=')[1]}"]), obs_dim=4, num_actions=2)
big = bytes(8 * 1024 * 1024)  # mmapped whatever the setting (over glibc's 128 kB starting threshold)
del big                        # glibc's dynamic threshold now rises to 8 MB
before = heap.stats()
buf = bytes(2 * 1024 * 1024)   # 2 MB: gets its own mmap only under a fixed threshold of 1 MB
during = heap.stats()
print(json.dumps({"mmapped": during["mmapped"] - before["mmapped"], "in_use": during["in_use"] - before["in_use"]}))
"""


def run_fresh(script: str, *args: str) -> dict:
    """``script``'s JSON output, run in a new interpreter."""
    out = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout)


def heap_growth(mode: str) -> dict[str, int]:
    return run_fresh(SCRIPT, mode)


@pytest.mark.parametrize("mode", ["dynamic", "zero", "learner=0"])
def test_glibc_dynamic_threshold_puts_a_large_buffer_in_the_heap(mode: str) -> None:
    grew = heap_growth(mode)
    assert grew["mmapped"] < 2 * MB <= grew["in_use"]


@pytest.mark.parametrize("mode", ["fixed", f"learner={MB}"])
def test_fixed_threshold_gives_a_large_buffer_its_own_mmap(mode: str) -> None:
    grew = heap_growth(mode)
    assert grew["mmapped"] >= 2 * MB > grew["in_use"]


STATS_SCRIPT = """
import json
from a2cper_dist.telemetry import heap
before = heap.stats()
blocks = [bytes(4000) + bytes([i % 256]) for i in range(10_000)]  # ~40 MB of heap chunks
during = heap.stats()
kept = blocks[-1:]  # pins the heap's top: the rest becomes free heap that malloc keeps
del blocks
after = heap.stats()
print(json.dumps({"before": before, "during": during, "after": after}))
"""


def test_stats_see_blocks_in_use_and_then_kept_free() -> None:
    s = run_fresh(STATS_SCRIPT)
    assert s["during"]["in_use"] - s["before"]["in_use"] > 30 * MB
    assert s["during"]["in_use"] - s["after"]["in_use"] > 30 * MB
    assert s["after"]["free"] - s["before"]["free"] > 30 * MB
