"""bench.race's medians, ratios, order and time limit on made-up runs, and the peer's settings and evaluation
(the runs themselves are the benchmark, not a test)."""

from __future__ import annotations

import argparse
import ast
import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from a2cper_dist import config
from a2cper_dist.runtime import seeding
from bench.race import (
    BUDGETS,
    DOORKEY,
    PEER,
    PEERS,
    PPO_PEER,
    RUN_TIMEOUT_S,
    SEEDS,
    a2cper_config,
    common_seeds,
    eval_curve,
    parse_seeds,
    peer_args,
    race_order,
    run_bounded,
    run_ours,
    summarize,
    table,
)
from bench.race import main as race_main

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_the_curves_kept_from_a_run_directory_skip_rows_without_a_value(tmp_path: Path) -> None:
    (tmp_path / "progress.csv").write_text("env_steps,eval_return_mean,train_return_mean\n"
                                           "500,,nan\n2500,101.25,22.5\n3000,,31.0\n")
    assert eval_curve(tmp_path) == [[2500, 101.25]]
    assert eval_curve(tmp_path, "train_return_mean") == [[2500, 22.5], [3000, 31.0]]
    assert eval_curve(tmp_path / "missing") == []


def test_the_peer_alone_is_summarized_over_its_own_seeds() -> None:
    sb3 = [run(1, True, 5000, 4.0), run(2, True, 9000, 8.0)]
    assert common_seeds([], sb3) == [1, 2] and common_seeds([run(1, True, 1, 1.0)], []) == [1]
    summary = summarize([], sb3, common_seeds([], sb3))
    assert summary["sb3_median_env_steps"] == 7000 and summary["sb3_median_train_seconds"] == 6.0
    assert summary["a2cper_all_solved_within_budget"] is None and summary["a2cper_median_seconds"] is None
    with pytest.raises(SystemExit):
        race_main(["--no-sb3", "--no-a2cper"])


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


PEER_SOURCE = PEER.read_text()


def peer_constant(name: str, source: str = PEER_SOURCE) -> object:
    """A top-level constant of a peer script, read without running it (it trains on import)."""
    for node in ast.parse(source).body:
        if isinstance(node, ast.Assign):
            for target in node.targets:
                names = target.elts if isinstance(target, ast.Tuple) else [target]
                values = node.value.elts if isinstance(node.value, ast.Tuple) else [node.value]
                for n, v in zip(names, values):
                    if isinstance(n, ast.Name) and n.id == name:
                        return ast.literal_eval(v)
    raise KeyError(name)


def peer_zoo(source: str = PEER_SOURCE) -> dict[str, dict[str, object]]:
    zoo = next(n.value for n in ast.parse(source).body
               if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", None) == "ZOO")
    assert isinstance(zoo, ast.Dict)
    return {ast.literal_eval(k): {kw.arg: ast.literal_eval(kw.value) for kw in v.keywords}
            for k, v in zip(zoo.keys, zoo.values) if isinstance(v, ast.Call)}


def test_every_raced_env_has_the_zoo_settings_and_lunarlander_has_the_zoos_own() -> None:
    zoo = peer_zoo()
    assert set(SEEDS) == set(BUDGETS) == set(RUN_TIMEOUT_S)
    for env_id in BUDGETS:
        assert env_id in peer_zoo(PEERS.get(env_id, PEER).read_text())
    assert zoo["LunarLander-v3"] == dict(n=100_000, learning_rate=6.3e-4, batch_size=128, buffer_size=50_000,
                                         learning_starts=0, gamma=0.99, target_update_interval=250, train_freq=4,
                                         gradient_steps=-1, exploration_fraction=0.12, exploration_final_eps=0.1)
    assert BUDGETS["LunarLander-v3"] == 200_000 and SEEDS["LunarLander-v3"] == ("0,1,2", "0,1,2")


def test_doorkey_races_the_zoos_ppo_settings() -> None:
    """rl-baselines3-zoo's hyperparams/ppo.yml (rl_zoo3 2.x, minigrid-defaults) for MiniGrid-DoorKey-5x5-v0."""
    assert PEERS[DOORKEY] == PPO_PEER and BUDGETS[DOORKEY] == 100_000
    source = PPO_PEER.read_text()
    assert peer_zoo(source)[DOORKEY] == dict(n=100_000, n_envs=8, n_steps=128, batch_size=64, gae_lambda=0.95,
                                             gamma=0.99, n_epochs=10, ent_coef=0.0, learning_rate=2.5e-4,
                                             clip_range=0.2)
    assert "FlatObsWrapper" in source and "VecNormalize(" in source and 'PPO("MlpPolicy"' in source


@pytest.mark.parametrize("env_id", sorted(BUDGETS))
def test_both_sides_are_scored_on_the_same_evaluation(env_id: str) -> None:
    """The peer evaluates the episodes our evaluator plays, as many, as often, with the env's config."""
    if env_id.startswith("MiniGrid"):
        pytest.importorskip("minigrid", reason="minigrid is in the envs extra: pip install -e '.[envs]'")
    source = PEERS.get(env_id, PEER).read_text()
    path = a2cper_config(env_id)
    assert path is not None
    cfg = config.load(path)
    assert (peer_constant("EVAL_STREAM", source), peer_constant("EVAL_SEED_OFFSET", source),
            peer_constant("EVAL_EPISODES", source)) == (seeding.EVAL, cfg.eval.seed_offset, cfg.eval.episodes) == \
        (2, 10_000, 20)
    if env_id == DOORKEY:  # the threshold and the interval reach the peer on its command line
        from a2cper_dist.runtime.envs import env_spec

        _, _, _, _, threshold, every = peer_args(env_id, 0)
        assert float(threshold) == env_spec(cfg.run.env_id).reward_threshold == 0.9
        assert int(every) == cfg.eval.every_env_steps == 5_000 and "num_timesteps % eval_every == 0" in source
    else:
        assert cfg.run.env_id == env_id and cfg.eval.every_env_steps == 2_500
        assert "num_timesteps % 2500 == 0" in source
    for seed in (0, 1, 2):
        peer = np.random.SeedSequence(seed, spawn_key=(2, 10_000)).generate_state(20)
        assert [int(s) for s in peer] == seeding.eval_seeds(seed, cfg.eval.seed_offset, cfg.eval.episodes)


def test_the_race_goes_seed_by_seed_and_compares_the_seeds_both_ran() -> None:
    assert race_order([0, 1, 2, 3], [0, 1, 2]) == [("a2cper_dist", 0), ("sb3", 0), ("a2cper_dist", 1), ("sb3", 1),
                                                   ("a2cper_dist", 2), ("sb3", 2), ("a2cper_dist", 3)]
    assert race_order([0], []) == [("a2cper_dist", 0)]
    ours = [run(0, True, 8000, 20.0), run(1, True, 6000, 30.0)]
    assert common_seeds(ours, [run(0, True, 12_500, 17.0)]) == [0]  # cut short after SB3's seed 0
    assert common_seeds(ours, []) == [0, 1]


def test_a_run_past_its_time_is_stopped_gracefully_then_killed(monkeypatch: pytest.MonkeyPatch) -> None:
    graceful = [sys.executable, "-c", "import time; time.sleep(30)"]
    proc, timed_out = run_bounded(graceful, 0.5)
    assert timed_out and proc.returncode == -signal.SIGTERM
    monkeypatch.setattr("bench.race.STOP_GRACE_S", 0.5)
    stubborn = [sys.executable, "-c", "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
                "print('up', flush=True); time.sleep(30)"]
    proc, timed_out = run_bounded(stubborn, 1.0)
    assert timed_out and proc.returncode == -signal.SIGKILL and proc.stdout == "up\n"
    proc, timed_out = run_bounded([sys.executable, "-c", "print(1)"], 30)
    assert not timed_out and proc.returncode == 0 and proc.stdout == "1\n"


def test_the_table_names_the_env_budget() -> None:
    ours = [run(0, True, 150_000, 900.0)]
    text = table(ours, [], summarize(ours, [], [0]), BUDGETS["LunarLander-v3"])
    assert "within 200,000 env steps: yes" in text and "150,000" in text


SUMMARY = {"solved": True, "solved_at_env_steps": 150_000, "solved_at_seconds": 900.0, "startup_seconds": 8.0,
           "updates": 75_000, "env_steps": 150_000, "updates_per_second": 90.0, "env_steps_per_second": 180.0,
           "eval_return_mean": 210.0}


def fake_launches(outcomes: list[str]):
    """A stand-in for run_bounded: each launch in turn fails at start-up, times out, or writes its summary."""
    calls: list[list[str]] = []
    envs: list[dict | None] = []

    def launch(cmd: list[str], timeout: float, env: dict | None = None) -> tuple[subprocess.CompletedProcess, bool]:
        calls.append(cmd)
        envs.append(env)
        outcome = outcomes[len(calls) - 1]
        if outcome == "summary":
            run_dir = Path(cmd[cmd.index("--run-dir") + 1])
            run_dir.mkdir(parents=True)
            (run_dir / "summary.json").write_text(json.dumps(SUMMARY))
            (run_dir / "progress.csv").write_text("env_steps,updates,eval_return_mean\n2504,641,-570.574\n"
                                                  "5013,1891,\n7540,3153,-35.726\n")
        err = "Exception: The current node timed out during startup." if outcome == "startup" else ""
        return subprocess.CompletedProcess(cmd, 1 if outcome == "startup" else 0, "", err), outcome == "timeout"

    launch.envs = envs  # type: ignore[attr-defined]
    return launch, calls


def test_a_run_whose_start_up_failed_is_started_once_more(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    launch, calls = fake_launches(["startup", "summary"])
    monkeypatch.setattr("bench.race.run_bounded", launch)
    r = run_ours("LunarLander-v3", 1, 2, [], tmp_path, 60)
    assert len(calls) == 2 and r["attempts"] == 2 and r["solved"] and r["solved_at_env_steps"] == 150_000
    assert r["first_error"] == ["Exception: The current node timed out during startup."]
    assert r["evals"] == [[2504, -570.57], [7540, -35.73]]  # the eval curve, rows without an evaluation left out
    assert calls[0][calls[0].index("--env") + 1] == "LunarLander-v3" and "200000" in calls[0]

    launch, calls = fake_launches(["startup", "startup"])
    monkeypatch.setattr("bench.race.run_bounded", launch)
    r = run_ours("LunarLander-v3", 1, 2, [], tmp_path / "twice", 60)
    assert len(calls) == 2 and "solved" not in r and r["first_error"] == r["error"]

    launch, calls = fake_launches(["timeout"])
    monkeypatch.setattr("bench.race.run_bounded", launch)
    r = run_ours("LunarLander-v3", 1, 2, [], tmp_path / "slow", 60)
    assert len(calls) == 1 and r["error"] == ["stopped after 60 s (--run-timeout)"]


def test_the_doorkey_config_sees_minigrids_image_as_an_image() -> None:
    """FilterObservation keeps the 7x7x3 image alone (the mission's Text is refused), so it stays a uint8 image
    (16 stem tokens for the attention encoder; the config's mlp flattens it); the registered env is MiniGrid's
    DoorKey-5x5 with the race's threshold."""
    pytest.importorskip("minigrid", reason="minigrid is in the envs extra: pip install -e '.[envs]'")
    from a2cper_dist.nn.networks import num_tokens
    from a2cper_dist.runtime.envs import EnvError, check_env, make_env_fn, resolve_env_id

    path = a2cper_config(DOORKEY)
    assert path is not None
    cfg = config.load(path)
    info = check_env(cfg.run.env_id, cfg.env)
    image = info.encoder.dim.image
    assert image is not None and (image.height, image.width, image.channels, image.layout) == (7, 7, 3, "hwc")
    assert num_tokens(info.encoder.dim, cfg.network.max_tokens, cfg.network.image_tokens) == 16  # the stem's grid
    assert info.reward_threshold == 0.9 and info.num_actions == 7
    ours, theirs = make_env_fn(cfg.run.env_id, cfg.env)(), gym.make(DOORKEY)
    assert np.array_equal(ours.reset(seed=3)[0]["image"], theirs.reset(seed=3)[0]["image"])
    assert gym.spec(resolve_env_id(cfg.run.env_id)).kwargs == gym.spec(DOORKEY).kwargs == {"size": 5}
    with pytest.raises(EnvError, match="mission"):
        check_env(DOORKEY)


def test_a_doorkey_race_launches_the_config_file(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    launch, calls = fake_launches(["summary"])
    monkeypatch.setattr("bench.race.run_bounded", launch)
    run_ours(DOORKEY, 0, 2, [], tmp_path, 60)
    assert calls[0][calls[0].index("--config") + 1].endswith("configs/minigrid-doorkey.yaml")
    assert "--env" not in calls[0] and "100000" in calls[0]


def test_the_ppo_peer_runs_evaluates_on_schedule_and_prints_its_line() -> None:
    """The real peer on a tiny budget: two rollouts of 8 x 128 env steps, an evaluation after each; a threshold
    above any return is never reached, one below every return is reached at the first evaluation."""
    pytest.importorskip("minigrid", reason="minigrid is in the envs extra: pip install -e '.[envs]'")
    pytest.importorskip("stable_baselines3")
    for threshold, evals in (("2.0", [1024, 2048]), ("-1.0", [1024])):
        proc = subprocess.run([sys.executable, str(PPO_PEER), DOORKEY, "0", "2048", threshold, "1024"],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        r = json.loads(proc.stdout.strip().splitlines()[-1])
        assert [e[0] for e in r["evals"]] == evals and all(0.0 <= e[1] <= 1.0 for e in r["evals"])
        assert r["peer"] == "sb3-ppo-zoo" and r["solved"] == (threshold == "-1.0")
        assert r["solved_at_env_steps"] == (1024 if r["solved"] else None)


def test_the_ppo_peer_refuses_an_interval_its_8_envs_never_land_on() -> None:
    pytest.importorskip("minigrid", reason="minigrid is in the envs extra: pip install -e '.[envs]'")
    pytest.importorskip("stable_baselines3")
    proc = subprocess.run([sys.executable, str(PPO_PEER), DOORKEY, "0", "2048", "0.9", "1020"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "multiple of the 8 envs" in proc.stderr


def test_a_race_with_a_config_file_and_a_cold_cache_launches_both(monkeypatch: pytest.MonkeyPatch,
                                                                   tmp_path: Path) -> None:
    """--config replaces the env's own file in every a2cper_dist launch; --cold-cache gives them all one inductor
    cache directory that did not exist before the race (the first run compiles cold, the later ones reuse it)."""
    launch, calls = fake_launches(["summary", "summary"])
    monkeypatch.setattr("bench.race.run_bounded", launch)
    out = tmp_path / "race.json"
    tuned = str(CONFIGS / "cartpole-tuned.yaml")
    assert race_main(["--config", tuned, "--seeds", "0,1", "--no-sb3", "--cold-cache", "--out", str(out)]) == 0
    assert [c[c.index("--config") + 1] for c in calls] == [tuned] * 2
    caches = {e["TORCHINDUCTOR_CACHE_DIR"] for e in launch.envs}  # type: ignore[attr-defined]
    assert len(caches) == 1 and not Path(caches.pop()).exists()  # the race's own directory, removed at its end
    doc = json.loads(out.read_text())
    assert doc["config"] == tuned and doc["cold_cache"] is True
    assert [r["inductor_cache"] for r in doc["a2cper_dist"]] == ["empty", "left by the runs before"]

    launch, calls = fake_launches(["summary"])
    monkeypatch.setattr("bench.race.run_bounded", launch)
    race_main(["--seeds", "0", "--no-sb3", "--out", str(out)])
    assert launch.envs == [None] and "--config" not in calls[0]  # type: ignore[attr-defined]


def test_a_config_for_another_env_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        race_main(["--config", str(CONFIGS / "acrobot.yaml"), "--no-sb3"])
    assert exc.value.code == 2 and "trains Acrobot-v1, not --env CartPole-v1" in capsys.readouterr().err
