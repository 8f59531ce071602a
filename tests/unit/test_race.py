"""bench.race's medians and ratios on made-up runs (the runs themselves are the benchmark, not a test)."""

from __future__ import annotations

import argparse
import math

import pytest

from bench.race import parse_seeds, summarize


def run(seed: int, solved: bool, steps: int | None, seconds: float | None) -> dict:
    return {"seed": seed, "solved": solved, "solved_at_env_steps": steps, "seconds_to_solve": seconds}


def test_medians_and_ratios_over_the_common_seeds() -> None:
    ours = [run(0, True, 8000, 20.0), run(1, True, 6000, 30.0), run(2, True, 10_000, 10.0), run(3, False, None, None)]
    sb3 = [run(0, True, 12_500, 17.0), run(1, True, 15_000, 30.0), run(2, True, 27_500, 44.0)]
    s = summarize(ours, sb3, [0, 1, 2])
    assert s["a2cper_median_seconds"] == 20.0 and s["a2cper_median_env_steps"] == 8000
    assert s["sb3_median_train_seconds"] == 30.0 and s["sb3_median_env_steps"] == 15_000
    assert s["seconds_ratio"] == pytest.approx(20 / 30) and s["env_steps_ratio"] == pytest.approx(8000 / 15_000)
    assert s["a2cper_all_solved_within_budget"] is False  # seed 3 did not solve, outside the common seeds too


def test_an_unsolved_run_cannot_improve_a_median() -> None:
    ours = [run(0, False, None, None), run(1, False, None, None), run(2, True, 5000, 5.0)]
    s = summarize(ours, [], [0, 1, 2])
    assert math.isinf(s["a2cper_median_seconds"]) and "seconds_ratio" not in s


def test_seed_lists() -> None:
    assert parse_seeds("0, 2,5") == [0, 2, 5]
    for bad in ("", "a,b"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_seeds(bad)
