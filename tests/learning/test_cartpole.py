"""A short fixed-seed learning run: the same wiring in-process, so it is deterministic."""

import pytest

from a2cper_dist import config
from a2cper_dist.runtime.driver import Driver
from a2cper_dist.runtime.envs import check_env

pytestmark = pytest.mark.learning


def test_cartpole_learns_in_8k_steps(tmp_path):
    cfg = config.load(None, ["run.in_process=true", "run.seed=0", "run.total_env_steps=8000", "run.early_stop=false",
                             "eval.every_env_steps=4000"])
    summary = Driver(cfg, check_env("CartPole-v1"), tmp_path, echo=lambda line: None).run()
    rows = (tmp_path / "progress.csv").read_text().splitlines()[1:]
    train_return = float(rows[-1].split(",")[5])
    # An untrained greedy policy scores about 9 and a random one about 22.
    assert summary["eval_return_mean"] >= 150, summary
    assert train_return >= 50
