"""Every evaluation episode ends: an env without a time limit is cut at the cap, and the cut is counted."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import tests.hostile_envs  # noqa: F401  (registers Endless-v0)
from a2cper_dist import config
from a2cper_dist.runtime.envs import check_env
from a2cper_dist.use.episodes import (
    MAX_STEP_REWARD,
    Evaluator,
    best_possible_mean,
    capped_line,
    episode_cap,
    run_episodes,
)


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


# ----------------------------------------------------------------------------- stopping once unreachable

class RandomLength(gym.Env):
    """Rewards in [0, 1] each step; terminates after a length its reset seed draws (or runs to the time limit)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.left = int(self.np_random.integers(1, 60))
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.left -= 1
        return np.zeros(2, np.float32), float(self.np_random.random()), self.left <= 0, False, {}


def random_length_info(threshold: float, cap: int = 50):
    from a2cper_dist.runtime.envs import EnvInfo, ObsEncoder

    return EnvInfo("RandomLength-v0", ObsEncoder(RandomLength.observation_space), 2, 0, threshold, cap)


def test_best_possible_mean_by_hand() -> None:
    returns, lengths = np.array([10.0, 3.0, 7.0]), np.array([10, 3, 7])
    active = np.array([False, True, True])
    # Episodes 2 and 3 can still earn 1 on each of their 20 - 3 and 20 - 7 steps left.
    assert best_possible_mean(returns, lengths, active, 20, 1.0) == pytest.approx((20 + 17 + 13) / 3)
    assert best_possible_mean(returns, lengths, active, 20, 0.5) == pytest.approx((20 + 0.5 * 30) / 3)
    assert best_possible_mean(returns, lengths, active, 20, -1.0) == pytest.approx(20 / 3)  # never below 0 a step
    assert best_possible_mean(returns, lengths, np.ones(3, bool), 10, 1.0) == pytest.approx((20 + 0 + 7 + 3) / 3)


def test_an_evaluation_that_could_still_pass_is_never_stopped_and_a_passing_one_is_whole() -> None:
    """Random episode lengths and rewards: a stopped evaluation's full mean misses the threshold, every other one
    is exactly the full evaluation, so whatever reaches the threshold was run to the end on all its episodes."""
    stopped_runs = passed = 0
    for trial in range(60):
        seeds = list(range(20 * trial, 20 * trial + 20))
        threshold = 12.0 + trial % 6  # around the mean of these episodes: some pass, some are stopped
        info = random_length_info(threshold)
        full = run_episodes(info, [RandomLength() for _ in seeds], seeds, always(0))
        early = run_episodes(info, [RandomLength() for _ in seeds], seeds, always(0), threshold=threshold,
                             max_step_reward=1.0)
        assert not full.stopped
        if early.stopped:
            stopped_runs += 1
            assert full.mean < threshold  # it could not have passed
            assert early.mean <= full.mean and sum(early.lengths) < sum(full.lengths)
        else:
            assert early == full
        if early.mean >= threshold:
            passed += 1
            assert not early.stopped and len(early.returns) == 20 and early.lengths == full.lengths
    assert stopped_runs > 10 and passed > 5  # both cases were exercised


def test_the_evaluator_stops_a_failing_cartpole_evaluation_and_never_one_of_an_env_it_has_no_bound_for() -> None:
    info = check_env("CartPole-v1")
    ev = Evaluator(info, 20, seeds=list(range(20)))

    class Left:
        greedy = staticmethod(always(0))

    result = ev.run(Left(), stop_early=True)  # type: ignore[arg-type]
    whole = ev.run(Left())  # type: ignore[arg-type]
    ev.close()
    assert MAX_STEP_REWARD["CartPole-v1"] == ev.max_step_reward == 1.0
    assert result.stopped and not whole.stopped and whole.mean < 475
    assert sum(result.lengths) < sum(whole.lengths) and result.mean <= whole.mean
    endless = check_env("tests.hostile_envs:Endless-v0")._replace(reward_threshold=1e9)
    ev = Evaluator(endless, 2, seeds=[0, 1], max_episode_steps=20)
    assert ev.max_step_reward is None  # not in MAX_STEP_REWARD: never stops early
    assert not ev.run(Left(), stop_early=True).stopped  # type: ignore[arg-type]
    ev.close()
