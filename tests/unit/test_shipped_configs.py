"""Every env config in configs/ trains: its env is made (the envs extra's Box2D, MinAtar and MiniGrid too), its
learner updates on what the workers collect, and the run ends with an evaluation, in a few hundred env steps."""

import json
from pathlib import Path

import numpy as np
import pytest

from a2cper_dist import config
from a2cper_dist.runtime.driver import Driver
from a2cper_dist.runtime.envs import check_env

REPO = Path(__file__).resolve().parents[2]
ENV_CONFIGS = sorted(p.name for p in (REPO / "configs").glob("*.yaml") if p.name != "default.yaml")


def test_the_shipped_configs_are_all_here() -> None:
    assert {"cartpole.yaml", "acrobot.yaml", "mountaincar.yaml", "lunarlander.yaml", "minigrid-doorkey.yaml",
            "minatar-breakout.yaml", "taxi.yaml"} <= set(ENV_CONFIGS)


@pytest.mark.parametrize("name", ENV_CONFIGS)
def test_a_shipped_config_trains_a_few_hundred_steps_in_process(tmp_path, monkeypatch, name: str) -> None:
    monkeypatch.chdir(REPO)  # bench.peers' env ids import from the repository
    monkeypatch.syspath_prepend(str(REPO))
    cfg = config.load(REPO / "configs" / name, [
        "run.in_process=true", "run.total_env_steps=500", "run.early_stop=false", "replay.min_size=256",
        "eval.episodes=1", "eval.every_env_steps=500", "worker.num_workers=1", "checkpoint.every_seconds=600"])
    info = check_env(cfg.run.env_id, cfg.env)
    Driver(cfg, info, tmp_path, echo=lambda line: None).run()
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "budget spent", summary
    assert summary["env_steps"] >= 500 and summary["updates"] > 0
    rows = (tmp_path / "progress.csv").read_text().splitlines()
    header, last = rows[0].split(","), rows[-1].split(",")
    assert np.isfinite(float(last[header.index("eval_return_mean")]))
