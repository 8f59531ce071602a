"""The pure parts of the search (``a2cper_dist.research.tune_space``): space file, objectives, penalty."""

from pathlib import Path

import pytest

from a2cper_dist import config as config_mod
from a2cper_dist.config import Config
from a2cper_dist.research import tune_space as ts
from a2cper_dist.research.tune_space import SeedResult, SpaceError

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "configs" / "tune" / "a2cper.yaml"


def space(**entries):
    return {"space": {k.replace("__", "."): v for k, v in entries.items()}}


def test_the_shipped_space_parses_and_holds_the_cartpole_defaults():
    params = ts.load_space(SHIPPED)
    keys = [p.key for p in params]
    assert {"learner.actor_lr", "learner.critic_lr", "learner.batch_size", "learner.replay_ratio", "worker.n_step",
            "learner.tau", "learner.target_update_period", "replay.alpha", "network.d_model",
            "network.hidden"} == set(keys)
    base = config_mod.load(REPO / "configs" / "cartpole.yaml")
    ts.check_space(params, base)
    defaults = ts.defaults_of(params, base)
    assert defaults["learner.replay_ratio"] == 1.0 and defaults["worker.n_step"] == 3
    assert all(p.contains(defaults[p.key]) for p in params), "the first trial should be the env's own config"


def test_kinds_parse_to_params():
    params = ts.parse_space(space(learner__actor_lr={"loguniform": ["1e-4", 3e-3]}, worker__n_step={"int": [1, 5]},
                                  learner__batch_size={"choice": [32, 64]}, replay__alpha={"uniform": [0, 1]},
                                  network__hidden={"logint": [16, 256]}), "x")
    assert params == [ts.Param("learner.actor_lr", "loguniform", (1e-4, 3e-3)),
                      ts.Param("worker.n_step", "int", (1, 5)),
                      ts.Param("learner.batch_size", "choice", (32, 64)),
                      ts.Param("replay.alpha", "uniform", (0.0, 1.0)),
                      ts.Param("network.hidden", "logint", (16, 256))]
    assert params[1].contains(5) and not params[1].contains(6) and not params[1].contains(2.5)
    assert params[2].contains(64) and not params[2].contains(64.0) and not params[2].contains(48)
    assert params[0].contains(1e-3) and not params[0].contains(1e-2) and not params[0].contains(True)


@pytest.mark.parametrize("doc, words", [
    (space(learner__nope={"uniform": [0, 1]}), "unknown config key"),
    (space(lerner__gamma={"uniform": [0, 1]}), "unknown config section"),
    (space(run__seed={"int": [0, 3]}), "set by the search"),
    (space(learner__gamma={"normal": [0, 1]}), "unknown distribution"),
    (space(learner__gamma={"uniform": [1, 0]}), "low < high"),
    (space(learner__gamma={"uniform": [0, 1, 2]}), "[low, high]"),
    (space(learner__actor_lr={"loguniform": [0, 1]}), "low > 0"),
    (space(worker__n_step={"int": [1, 2.5]}), "integer ends"),
    (space(learner__batch_size={"choice": [32]}), "two or more"),
    (space(learner__batch_size={"uniform": [0, 1], "choice": [1, 2]}), "expected one of"),
    ({"space": {}}, "space must map"),
    ({"space": {"learner.gamma": {"uniform": [0, 1]}}, "extra": 1}, "one top-level key"),
])
def test_bad_space_names_the_problem(doc, words):
    with pytest.raises(SpaceError, match=None) as info:
        ts.parse_space(doc, "space.yaml")
    assert words in str(info.value) and "space.yaml" in str(info.value)


def test_check_space_refuses_an_end_that_makes_an_invalid_config():
    params = ts.parse_space(space(network__d_model={"choice": [32, 30]}), "x")  # 4 heads do not divide 30
    with pytest.raises(SpaceError, match="network.d_model: the value 30"):
        ts.check_space(params, Config())
    ts.check_space(ts.parse_space(space(network__d_model={"choice": [32, 64]}), "x"), Config())


def test_load_space_errors():
    with pytest.raises(SpaceError, match="no such file"):
        ts.load_space("/nonexistent/space.yaml")


def test_overrides_load_into_the_config():
    settings = {"learner.actor_lr": 3e-4, "learner.batch_size": 64, "replay.prioritized": False}
    cfg = config_mod.load(None, ts.overrides(settings))
    assert (cfg.learner.actor_lr, cfg.learner.batch_size, cfg.replay.prioritized) == (3e-4, 64, False)
    assert ts.differing(settings, {"learner.actor_lr": 3e-4, "learner.batch_size": 128}) == {
        "learner.batch_size": 64, "replay.prioritized": False}


def test_seed_cost_and_the_penalty():
    solved = SeedResult(seed=0, solved=True, env_steps=7_500, seconds=12.5, auc=300.0)
    unsolved = SeedResult(seed=1, solved=False, env_steps=50_000, seconds=80.0, auc=120.0)
    assert ts.seed_cost(solved, "seconds", 50_000, 1.0) == 12.5
    assert ts.seed_cost(solved, "env_steps", 50_000, 1.0) == 7_500
    assert ts.seed_cost(unsolved, "seconds", 50_000, 1.0) == 160.0  # the time it ran, doubled
    assert ts.seed_cost(unsolved, "env_steps", 50_000, 0.5) == 75_000  # the budget, plus half
    assert ts.seed_cost(unsolved, "auc", 50_000, 1.0) == 120.0  # no penalty: a lower area already
    failed = SeedResult(seed=2, solved=False, env_steps=0, seconds=3.0, error="boom")
    assert ts.seed_cost(failed, "auc", 50_000, 1.0) == ts.NO_CURVE_AUC


def test_objective_is_the_median_cost_or_the_mean_area():
    rs = [SeedResult(0, True, 5_000, 10.0, 400.0), SeedResult(1, True, 20_000, 30.0, 200.0),
          SeedResult(2, False, 50_000, 70.0, 100.0)]
    assert ts.objective_value(rs, "seconds", 50_000, 1.0) == 30.0
    assert ts.objective_value(rs, "env_steps", 50_000, 1.0) == 20_000
    assert ts.objective_value(rs[:1] + rs[2:], "env_steps", 50_000, 1.0) == (5_000 + 100_000) / 2
    assert ts.objective_value(rs, "auc", 50_000, 1.0) == pytest.approx(700 / 3)
    with pytest.raises(ValueError, match="unknown objective"):
        ts.objective_value(rs, "reward", 50_000, 1.0)
    assert ts.is_better(1.0, 2.0, "seconds") and not ts.is_better(1.0, 2.0, "auc") and ts.is_better(5, None, "auc")


def test_curve_auc_by_hand():
    # Evaluations at 2.5k (100), 5k (300), solved at 7.5k (480), budget 10k:
    # 0-2.5k holds the first value 100, 2.5k-5k 100, 5k-7.5k 300, 7.5k-10k 480 -> (250+250+750+1200)k / 10k
    assert ts.curve_auc([(2_500, 100.0), (5_000, 300.0), (7_500, 480.0)], 10_000) == pytest.approx(245.0)
    assert ts.curve_auc([(2_500, -500.0)], 10_000) == -500.0
    assert ts.curve_auc([(5_000, 10.0), (20_000, 30.0)], 10_000) == 10.0  # past the budget: cut off
    with pytest.raises(ValueError):
        ts.curve_auc([], 10_000)


def test_optuna_distributions():
    pytest.importorskip("optuna")
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    params = ts.parse_space(space(learner__actor_lr={"loguniform": [1e-4, 1e-2]}, worker__n_step={"int": [1, 5]},
                                  learner__batch_size={"choice": [32, 64]}), "x")
    lr, n, b = (p.distribution() for p in params)
    assert lr == FloatDistribution(1e-4, 1e-2, log=True)
    assert n == IntDistribution(1, 5)
    assert b == CategoricalDistribution([32, 64])
