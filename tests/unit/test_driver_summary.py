"""A run stopped between two evaluations reports how far it got, not how far the last evaluation was."""

import json

import pytest

from a2cper_dist import config
from a2cper_dist.persist.checkpoint import latest_checkpoint
from a2cper_dist.runtime.driver import Driver
from a2cper_dist.runtime.envs import check_env


def test_an_interrupted_run_reports_its_live_counters(tmp_path):
    cfg = config.load(None, ["run.in_process=true", "run.total_env_steps=20000", "run.early_stop=false",
                             "eval.every_env_steps=1000", "eval.episodes=2", "replay.min_size=500",
                             "worker.num_workers=2", "checkpoint.every_seconds=600"])
    seen: dict = {}

    def interrupt(backend, snap):
        env_steps = sum(s.env_steps for s in snap.workers)
        if 1300 < env_steps < 1900:  # after the first evaluation (1,000), before the second
            seen.update(env_steps=env_steps, updates=snap.learner["updates"])
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Driver(cfg, check_env(cfg.run.env_id), tmp_path, echo=lambda line: None, on_poll=interrupt).run()
    assert seen, "the run never stopped between its first two evaluations"
    summary = json.loads((tmp_path / "summary.json").read_text())
    rows = (tmp_path / "progress.csv").read_text().splitlines()[1:]
    assert len(rows) == 1 and int(rows[0].split(",")[0]) < seen["env_steps"]
    assert summary["status"] == "interrupted"
    assert (summary["env_steps"], summary["updates"]) == (seen["env_steps"], seen["updates"])
    final = latest_checkpoint(tmp_path / "checkpoints", cfg.checkpoint.max_bytes)
    assert final.driver["env_steps"] == summary["env_steps"]
