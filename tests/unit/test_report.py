"""The report's measures on hand-made curves, and the experiment's suite checks."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from a2cper_dist.research import experiment, report


def rows(*points):
    return [{"env_steps": s, "eval_return_mean": r, "episodes": e} for s, r, e in points]


def test_first_at_threshold_auc_and_fluctuation() -> None:
    r = rows((1000, 10.0, 50), (2000, 480.0, 90), (3000, 400.0, 120), (4000, 500.0, 130))
    assert report.first_at(r, 475.0, "env_steps") == 2000
    assert report.first_at(r, 475.0, "episodes") == 90
    assert report.first_at(r, 600.0, "env_steps") == math.inf
    # trapezoids: (10+480)/2 + (480+400)/2 + (400+500)/2, each over 1000 steps, averaged over 3000
    assert report.auc(r) == pytest.approx((245 + 440 + 450) / 3)
    assert report.fluctuation(r, 475.0) == pytest.approx(float(__import__("numpy").std([480, 400, 500])))
    assert math.isnan(report.fluctuation(r, 600.0))


def test_quantiles_keep_unsolved_seeds_infinite() -> None:
    assert report.quantiles([3.0, 1.0, 2.0, math.inf, 5.0]) == (2.0, 3.0, 5.0)
    lo, med, hi = report.quantiles([1.0, math.inf, math.inf, math.inf, 2.0])
    assert lo == 2.0 and med == math.inf and hi == math.inf
    assert report.fmt_steps((2000.0, math.inf, math.inf), 2, 5) == "not solved (2/5 solved)"
    assert report.fmt_steps((1000.0, 1500.0, 2500.0), 5, 5) == "1.5k [1.0k, 2.5k]"


def args(**kw):
    base = dict(preset=None, suite=None, envs=None, algos=None, budget=None, seeds=None, out=None, reference=False)
    return argparse.Namespace(**{**base, **kw})


def test_suite_errors_are_messages(tmp_path) -> None:
    with pytest.raises(experiment.ExperimentError, match="--preset, --suite"):
        experiment.load_suite(args())
    with pytest.raises(experiment.ExperimentError, match="unknown algorithm 'ppo'"):
        experiment.load_suite(args(envs="CartPole-v1", algos="a2cper,ppo", budget=1000))
    bad = tmp_path / "s.yaml"
    bad.write_text("envs: {CartPole-v1: 1000}\nseeds: 2\nvariants: {dqn: {budget: {Pong-v5: 10}}}\n")
    with pytest.raises(experiment.ExperimentError, match="Pong-v5"):
        experiment.load_suite(args(suite=str(bad)))
    with pytest.raises(experiment.ExperimentError, match="no such file"):
        experiment.load_suite(args(suite=str(tmp_path / "missing.yaml")))


def test_plan_goes_env_by_env_main_comparison_first() -> None:
    suite = experiment.load_suite(args(suite="configs/experiments/paper.yaml"))
    jobs = experiment.plan(suite, use_ray=False)
    names = [j.variant.name for j in jobs]
    envs = [j.env_id for j in jobs]
    assert envs == sorted(envs, key=list(suite.envs).index)  # env by env
    cartpole = [j for j in jobs if j.env_id == "CartPole-v1"]
    first_ablation = next(i for i, j in enumerate(cartpole) if j.variant.ablation)
    assert all(not j.variant.ablation for j in cartpole[:first_ablation])
    assert all(j.variant.ablation for j in cartpole[first_ablation:])
    assert all(j.env_id == "CartPole-v1" and j.seed < 3 for j in jobs if j.variant.ablation)
    assert names.count("a2cper") == 3 * len(suite.seeds)
    reinforce_cartpole = next(j for j in jobs if j.variant.name == "reinforce" and j.env_id == "CartPole-v1")
    assert reinforce_cartpole.budget == 200_000 and "--no-early-stop" in reinforce_cartpole.command
    assert len({j.run_dir for j in jobs}) == len(jobs)


def test_cluster_jobs_carry_the_address_and_stay_done_on_another_cluster(tmp_path) -> None:
    suite = experiment.load_suite(args(envs="CartPole-v1", algos="a2cper", budget=1000, seeds=1,
                                       out=str(tmp_path)))
    (job,) = experiment.plan(suite, use_ray=False, address="10.0.0.5:6379")
    assert job.command[job.command.index("--address") + 1] == "10.0.0.5:6379" and "--in-process" not in job.command
    job.run_dir.mkdir(parents=True)
    marker = {"command": job.command[1:], "returncode": 0}
    (job.run_dir / "experiment.json").write_text(json.dumps(marker))
    (moved,) = experiment.plan(suite, use_ray=False, address="10.0.0.9:6379")
    assert experiment.is_done(moved)  # the same run, on another cluster
    (local,) = experiment.plan(suite, use_ray=False)
    assert not experiment.is_done(local)  # in-process is another run
    assert experiment.main(["--envs", "CartPole-v1", "--algos", "a2cper", "--budget", "10", "--ray",
                            "--address", "h:1"]) == 2


def test_curves_are_interpolated_onto_a_common_grid() -> None:
    a = {"rows": rows((1000, 0.0, 1), (2100, 110.0, 2), (3000, 200.0, 3))}
    b = {"rows": rows((1200, 10.0, 1), (2000, 20.0, 2), (3300, 30.0, 3))}
    x, y = report.aligned([a, b], "eval_return_mean", 1000)
    assert x.tolist() == [1200, 2000, 3000]  # from the latest start to the earliest end
    assert y[0].tolist() == pytest.approx([20.0, 100.0, 200.0])
    assert y[1].tolist() == pytest.approx([10.0, 20.0, 20.0 + 10.0 * 1000 / 1300])


def test_ablation_lines_compare_with_full_a2cper() -> None:
    def row(variant, steps, auc):
        return {"env": "CartPole-v1", "variant": variant, "steps_quantiles": (steps, steps, steps), "solved": 3,
                "seeds": 3, "auc": auc, "fluctuation": 1.0, "final_return_mean": 500.0, "wall_seconds": 10.0}

    suite = {"variants": {"a2cper-uniform": {"set": ["replay.prioritized=false"]}}}
    lines = report.ablation_lines([row("a2cper", 15000.0, 450.0), row("a2cper-uniform", 10000.0, math.inf)], suite)
    assert len(lines) == 1
    assert "`replay.prioritized=false`" in lines[0] and "15.0k -> 10.0k" in lines[0] and "AUC 450.0 -> -" in lines[0]


def test_the_tuned_suite_runs_the_settings_of_the_tuned_config() -> None:
    """configs/experiments/tuned.yaml's a2cper-tuned is configs/cartpole-tuned.yaml (as --set overrides), run
    beside the env's own config on the same seeds and budget."""
    from a2cper_dist import config as config_mod

    suite = experiment.load_suite(args(suite="configs/experiments/tuned.yaml"))
    jobs = experiment.plan(suite, use_ray=False)
    by_variant = {v: sorted(j.seed for j in jobs if j.variant.name == v) for v in ("a2cper", "a2cper-tuned")}
    assert by_variant["a2cper"] == by_variant["a2cper-tuned"] == list(range(5))
    tuned = next(v for v in suite.variants if v.name == "a2cper-tuned")
    from_suite = config_mod.load("configs/cartpole.yaml", list(tuned.overrides))
    from_file = config_mod.load("configs/cartpole-tuned.yaml", [])
    assert from_suite == from_file
    assert from_suite != config_mod.load("configs/cartpole.yaml", [])
