"""Every evaluation episode ends: an env without a time limit is cut at the cap, and the cut is counted."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import tests.hostile_envs  # noqa: F401  (registers Endless-v0)
from a2cper_dist import config
from a2cper_dist.runtime.envs import check_env
from a2cper_dist.use.episodes import Evaluator, capped_line, episode_cap, run_episodes


def always(action: int):
    return lambda x: np.full(len(x), action, np.int64)


def test_an_env_without_a_time_limit_is_cut_at_the_cap_and_the_cut_is_counted() -> None:
    info = check_env("tests.hostile_envs:Endless-v0")
    assert info.max_episode_steps is None
    envs = [gym.make("Endless-v0") for _ in range(3)]
    seen: list[int] = []
    result = run_episodes(info, envs, [0, 1, 2], always(0), after_step=seen.append, max_steps=37)
    assert result.lengths == [37, 37, 37] and result.returns == [37.0] * 3 and result.capped == 3
    assert len(seen) == 3 * (37 + 1)  # each reset and each step, no more
    assert "3 of 3 evaluation episode(s) cut at 37 steps" in capped_line(result, 37)


def test_the_env_s_own_time_limit_wins_and_its_truncation_is_not_a_cut() -> None:
    info = check_env("CartPole-v1")
    assert episode_cap(info, 5) == 500 and episode_cap(check_env("tests.hostile_envs:Endless-v0"), 5) == 5
    assert episode_cap(check_env("tests.hostile_envs:Endless-v0")) == config.EvalConfig().max_episode_steps
    envs = [gym.make("CartPole-v1") for _ in range(2)]
    result = run_episodes(info, envs, [0, 1], always(0))  # pushing left fails in a few steps
    assert result.capped == 0 and all(n < 30 for n in result.lengths)


def test_the_evaluator_caps_at_the_run_s_eval_max_episode_steps() -> None:
    cfg = config.load(None, ["eval.max_episode_steps=25"])
    info = check_env("tests.hostile_envs:Endless-v0")
    ev = Evaluator(info, 2, seeds=[0, 1], max_episode_steps=cfg.eval.max_episode_steps)

    class Greedy:
        greedy = staticmethod(always(1))

    result = ev.run(Greedy())  # type: ignore[arg-type]
    ev.close()
    assert result.lengths == [25, 25] and result.capped == 2


def test_a_cap_below_one_is_refused() -> None:
    with pytest.raises(config.ConfigError, match="eval.max_episode_steps must be >= 1"):
        config.load(None, ["eval.max_episode_steps=0"])
