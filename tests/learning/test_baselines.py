"""Each baseline learns CartPole-v1 in the same runtime: fixed seed, in-process (deterministic: evaluations
fall at fixed step counts, see ``InProcessBackend.advance``).

Budgets are about twice what seed 0 needed when measured (dqn 10.4k, acer 18.9k, ac 15.7k,
reinforce 44.5k env steps to a greedy mean of 475), far below the issue's usual budgets
(dqn 50k, acer 100k, reinforce and ac 200k). Since the seeds come from ``SeedSequence``
(2026-12-15) DQN's seed 0 needs 15.0k with its 40k budget (its epsilon schedule scales with the
budget; 20.0k of 60k, and seeds 1 and 2 15.0k and 20.0k of 60k), so its budget is 40k; the others
still solved within theirs.
"""

import pytest

from a2cper_dist import config
from a2cper_dist.runtime.driver import Driver
from a2cper_dist.runtime.envs import check_env

pytestmark = pytest.mark.learning


@pytest.mark.parametrize("algo, budget", [("dqn", 40_000), ("acer", 40_000), ("ac", 35_000), ("reinforce", 90_000)])
def test_baseline_solves_cartpole(tmp_path, algo, budget):
    cfg = config.load(None, [f"run.algo={algo}", "run.in_process=true", "run.seed=0", f"run.total_env_steps={budget}",
                             "checkpoint.every_seconds=0"])
    summary = Driver(cfg, check_env("CartPole-v1"), tmp_path, echo=lambda line: None).run()
    # A random policy scores about 22; 475 is the env's reward threshold (mean of 20 greedy episodes).
    assert summary["solved"], summary
    assert summary["algo"] == algo and summary["eval_return_mean"] >= 475
