"""The parts of the search that need no Ray: space file, objectives, penalty (``tune_space``), what OUT holds
(``tune_results``), a trial's config and placement group (``tune``)."""

import json
import math
from pathlib import Path

import pytest

from a2cper_dist import config as config_mod
from a2cper_dist.config import Config, ConfigError
from a2cper_dist.research import tune_results as tr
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
    assert ts.seed_cost(unsolved, "seconds", 50_000, 1.0) == 160.0 + ts.UNSOLVED_SECONDS  # its time, doubled
    assert ts.seed_cost(unsolved, "env_steps", 50_000, 0.5) == 75_000  # the budget, plus half
    assert ts.seed_cost(unsolved, "auc", 50_000, 1.0) == 120.0  # no penalty: a lower area already
    failed = SeedResult(seed=2, solved=False, env_steps=0, seconds=3.0, error="boom")
    assert ts.seed_cost(failed, "auc", 50_000, 1.0) == ts.NO_CURVE_AUC
    assert ts.seed_cost(failed, "seconds", 50_000, 1.0) == math.inf  # 3 s of a crash is not fast
    assert ts.seed_cost(failed, "env_steps", 50_000, 1.0) == math.inf
    assert ts.objective_value([solved, failed, unsolved], "seconds", 50_000, 1.0) == 160.0 + ts.UNSOLVED_SECONDS
    # the median still ranks


def test_a_fast_unsolved_setting_never_ranks_above_a_slow_solving_one():
    """Under ``seconds``, a setting that spends its budget quickly without solving (a low replay ratio) must rank
    after one that solves every seed slowly; the env-step budget already did that for ``env_steps``."""
    fast = [SeedResult(seed=s, solved=False, env_steps=30_000, seconds=63.0) for s in range(3)]
    slow = [SeedResult(seed=s, solved=True, env_steps=17_000, seconds=225.0) for s in range(3)]
    for objective in ("seconds", "env_steps"):
        assert ts.objective_value(fast, objective, 30_000, 1.0) > ts.objective_value(slow, objective, 30_000, 1.0)
    one_miss = [*slow[:2], fast[2]]  # the median of three ignores one unsolved seed, as for env_steps
    assert ts.objective_value(one_miss, "seconds", 30_000, 1.0) == 225.0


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


# --- what OUT holds (a2cper_dist.research.tune_results), from hand-made records ---


def record(trial, objective, status="complete", **settings):
    seeds = [SeedResult(0, status == "complete", 5_000, 9.5), SeedResult(1, False, 20_000, 30.0)]
    return tr.TrialRecord(trial, {"learner.actor_lr": 1e-3, "worker.n_step": 3, **settings}, seeds, objective, status)


def test_ranked_puts_complete_trials_first_then_stopped_then_failed():
    rs = [record(1, 30.0), record(2, 5.0, "stopped"), record(3, 12.0), record(4, None, "error")]
    assert [r.trial for r in tr.ranked(rs, "seconds")] == [3, 1, 2, 4]
    assert [r.trial for r in tr.ranked(rs, "auc")] == [1, 3, 2, 4]  # the larger area first
    assert tr.best(rs, "seconds").trial == 3 and tr.best(rs, "auc").trial == 1
    assert tr.best([record(1, 5.0, "stopped")], "seconds") is None  # only a trial that ran every seed wins
    crashed = tr.TrialRecord(5, {}, [SeedResult(0, False, 0, 1.0, None, "boom")], 1.0, "complete")
    assert tr.best([crashed], "auc") is None  # nor one whose run failed


def test_records_round_trip_and_a_cut_off_last_line_is_skipped(tmp_path):
    rs = [record(1, 30.0, **{"learner.batch_size": 64}), record(2, 12.0)]
    for r in rs:
        tr.append_record(tmp_path, r)
    with open(tmp_path / tr.RECORDS, "a") as f:
        f.write('{"trial": 3, "settings": {')  # a kill in the middle of a write
    assert tr.read_records(tmp_path) == rs
    assert tr.read_records(tmp_path / "none") == []


def test_progress_line_shows_what_differs_from_the_defaults():
    defaults = {"learner.actor_lr": 1e-3, "worker.n_step": 3}
    line = tr.progress_line(record(2, 12.0, **{"worker.n_step": 5}), 20, "seconds", record(1, 10.0), defaults)
    assert line == "trial 2/20: worker.n_step=5 | median seconds to solve 12 (1/2 solved) | best 10 (trial 1)"
    line = tr.progress_line(record(1, 25_100.0, "stopped"), 20, "env_steps", None, defaults)
    assert line.startswith("trial 1/20: the env's config | median env steps to solve 25,100 (0/2 solved, stopped "
                           "early)")
    unsolved = record(4, 265.0 + ts.UNSOLVED_SECONDS)  # the median seed unsolved: ranked past every solved one
    line = tr.progress_line(unsolved, 20, "seconds", unsolved, defaults)
    assert "median seconds to solve unsolved (265 s with the penalty) (1/2 solved) | best unsolved (265 s" in line
    assert tr.objective_text(25_100.0, "env_steps") == "25,100" and tr.objective_text(None, "seconds") == "None"
    failed = tr.TrialRecord(3, dict(defaults), [], None, "error", "ConfigError: bad")
    assert "failed: ConfigError: bad" in tr.progress_line(failed, 20, "seconds", None, defaults)


def test_table_is_sorted_by_the_objective():
    text = tr.table([record(1, 30.0), record(2, 12.0, **{"learner.actor_lr": 3e-4})], "seconds",
                    {"learner.actor_lr": 1e-3, "worker.n_step": 3}, "Tuning X")
    rows = [line for line in text.splitlines() if line.startswith("| 1 ") or line.startswith("| 2 ")]
    assert rows[0].startswith("| 1 | 2 | complete | 12 | 0: 5,000 / 9.5 s; 1: 20,000 / 30.0 s x | "
                              "learner.actor_lr=0.0003")
    assert rows[1].startswith("| 2 | 1 | complete | 30 |") and rows[1].endswith("the env's config |")


def test_best_yaml_loads_with_config_load(tmp_path):
    base = {"run": {"env_id": "CartPole-v1", "total_env_steps": 50_000}, "learner": {"replay_ratio": 1.0}}
    winner = record(4, 9.0, **{"learner.batch_size": 64, "replay.alpha": 0.5})
    path = tmp_path / "best.yaml"
    path.write_text(tr.best_yaml(base, winner, "Tuned by a test\nsecond line"))
    assert path.read_text().startswith("# Tuned by a test\n# second line\n")
    cfg = config_mod.load(path)
    assert (cfg.run.env_id, cfg.run.total_env_steps, cfg.learner.replay_ratio) == ("CartPole-v1", 50_000, 1.0)
    assert (cfg.learner.batch_size, cfg.replay.alpha, cfg.worker.n_step, cfg.learner.actor_lr) == (64, 0.5, 3, 1e-3)


def test_importances_need_two_complete_trials():
    pytest.importorskip("optuna")
    params = ts.parse_space(space(learner__actor_lr={"loguniform": [1e-4, 1e-2]}, worker__n_step={"int": [1, 5]}), "x")
    assert "needs two or more" in tr.importances([record(1, 3.0), record(2, 4.0, "stopped")], params, "seconds")["note"]
    rs = [record(i, float(n), **{"worker.n_step": n, "learner.actor_lr": 1e-3 * (1 + i % 2)})
          for i, n in enumerate([1, 2, 3, 4, 5, 1, 2, 3], 1)]
    got = tr.importances(rs, params, "seconds")
    assert set(got["importances"]) == {"learner.actor_lr", "worker.n_step"} and got["trials"] == 8
    assert got["importances"]["worker.n_step"] > got["importances"]["learner.actor_lr"]  # the objective is n_step


# --- the search's wiring that needs no Ray (a2cper_dist.research.tune) ---


def test_bundles_hold_the_driver_and_all_of_the_run():
    from a2cper_dist.research.tune import DRIVER_CPUS, bundles

    cfg = config_mod.load(None, ["worker.num_workers=3", "resources.learner_resources={GPU: 1}",
                                 "resources.replay_resources={memory_node: 1}"])
    assert bundles(cfg) == [{"CPU": DRIVER_CPUS}, {"CPU": 1.0 + 0.5 + 3 * 0.25, "GPU": 1.0, "memory_node": 1.0}]
    zero = config_mod.load(None, ["resources.worker_cpus=0", "resources.replay_cpus=0", "resources.learner_cpus=0",
                                  "resources.learner_resources={GPU: 0.5}"])
    assert bundles(zero) == [{"CPU": DRIVER_CPUS}, {"GPU": 0.5}]  # a zero amount is left out of a bundle


def test_a_trial_config_layers_the_settings_on_the_env_config(tmp_path):
    from a2cper_dist.research import tune as tune_mod

    args = tune_mod.build_parser().parse_args(["--env", "CartPole-v1", "--out", str(tmp_path / "o"),
                                               "--total-env-steps", "9000", "--set", "eval.episodes=3"])
    search = tune_mod.resolve(args)
    assert search.config_path == str(REPO / "configs" / "cartpole.yaml") and search.budget == 9000
    cfg = search.config({"learner.batch_size": 64, "worker.n_step": 2}, seed=4)
    assert (cfg.run.seed, cfg.run.total_env_steps, cfg.eval.episodes) == (4, 9000, 3)
    assert (cfg.learner.batch_size, cfg.worker.n_step, cfg.learner.replay_ratio) == (64, 2, 1.0)
    assert cfg.checkpoint.every_seconds == 0 and cfg.run.early_stop
    assert tune_mod.base_sections(search) == {"run": {"env_id": "CartPole-v1", "total_env_steps": 9000},
                                              "learner": {"replay_ratio": 1.0}, "eval": {"episodes": 3}}


def test_a_killed_search_reopens_its_study_with_the_running_trial_failed(tmp_path):
    optuna = pytest.importorskip("optuna")
    from a2cper_dist.research import tune as tune_mod

    args = tune_mod.build_parser().parse_args(["--env", "CartPole-v1", "--out", str(tmp_path)])
    search = tune_mod.resolve(args)
    _, study = tune_mod.open_study(search, "minimize")
    dist = {"x": optuna.distributions.FloatDistribution(0.0, 1.0)}
    done = study.ask(dist)
    study.tell(done, 3.0)
    study.ask(dist)  # running when the search was killed
    _, again = tune_mod.open_study(search, "minimize")
    assert [t.state.name for t in again.trials] == ["COMPLETE", "FAIL"]
    assert again.best_value == 3.0 and (tmp_path / "optuna.journal").is_file()


def test_a_rerun_must_ask_for_the_same_search(tmp_path):
    from a2cper_dist.research import tune as tune_mod

    def search(*extra):
        return tune_mod.resolve(tune_mod.build_parser().parse_args(["--out", str(tmp_path / "o"), *extra]))

    out = tmp_path / "o"
    out.mkdir()
    (out / "search.json").write_text(json.dumps(search().key()))
    tune_mod.check_resume(search(), out)
    with pytest.raises(ConfigError, match="differs in objective, penalty"):
        tune_mod.check_resume(search("--objective", "auc", "--penalty", "2"), out)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "file").write_text("x")
    with pytest.raises(ConfigError, match="holds no search.json"):
        tune_mod.check_resume(search(), tmp_path / "full")


def test_the_early_stopping_rules_know_the_metric_and_the_seeds(tmp_path):
    pytest.importorskip("ray.tune")
    from ray.tune.schedulers import ASHAScheduler, MedianStoppingRule

    from a2cper_dist.research import tune as tune_mod

    def scheduler(*flags):
        args = tune_mod.build_parser().parse_args(["--out", str(tmp_path), *flags])
        return tune_mod.scheduler(tune_mod.resolve(args))

    asha = scheduler("--seeds", "0,1,2", "--objective", "auc", "--early-stop", "asha")
    assert isinstance(asha, ASHAScheduler) and (asha._metric, asha._mode, asha._max_t) == ("objective", "max", 3)
    median = scheduler()  # the default
    assert isinstance(median, MedianStoppingRule) and (median._metric, median._mode) == ("objective", "min")
    assert scheduler("--seeds", "0") is None and scheduler("--early-stop", "none") is None


def test_the_default_space_is_found_where_launch_finds_an_envs_config(tmp_path, monkeypatch):
    """configs/tune/a2cper.yaml under the working directory first (the image's /app, where a non-editable install
    has no repository beside the package), else the repository's."""
    from a2cper_dist.research import tune as tune_mod

    monkeypatch.chdir(tmp_path)
    assert tune_mod.default_space() == REPO / "configs" / "tune" / "a2cper.yaml"
    own = tmp_path / "configs" / "tune" / "a2cper.yaml"
    own.parent.mkdir(parents=True)
    own.write_text("space:\n  learner.batch_size: {choice: [32, 64]}\n")
    args = tune_mod.build_parser().parse_args(["--env", "CartPole-v1", "--out", str(tmp_path / "o")])
    search = tune_mod.resolve(args)
    assert tune_mod.default_space() == own and [p.key for p in search.space] == ["learner.batch_size"]
