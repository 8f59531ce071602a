"""bench.adoption, bench.wakeups and bench.compile_cost: bad arguments are refused without a traceback; the wakeups
table's rows are measured."""

from __future__ import annotations

from bench import adoption, compile_cost, wakeups


def test_bad_arguments_are_refused_before_anything_starts(capsys):
    assert adoption.main(["--subscribers", "0"]) == 2
    assert adoption.main(["--ways", "ref,copies"]) == 2
    assert wakeups.main(["--steps", "0"]) == 2
    assert compile_cost.main(["--set", "learner.batch_size=0"]) == 2
    assert "--subscribers >= 1" in capsys.readouterr().err


def test_the_step_after_each_wait_is_timed_on_its_own():
    rows = wakeups.after_waits(steps=3)
    assert [r["sleep_ms"] for r in rows[:-1]] == list(wakeups.GAPS_MS)
    for r in rows[:-1]:  # the step's own CPU is part of all the CPU the loop used
        assert 0 < r["work_cpu_us_per_vector_step"] <= r["all_cpu_us_per_vector_step"] + 1
    assert rows[-1]["bare_sleep_4ms_cpu_us"] >= 0
