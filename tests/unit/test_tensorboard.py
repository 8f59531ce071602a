"""The optional TensorBoard writer: the scalars it picks, and the event file read back."""

import math

import pytest

from a2cper_dist.telemetry import tensorboard

pytest.importorskip("tensorboard")


def test_scalars_are_progress_columns_and_learner_losses():
    row = {"env_steps": 2000, "updates": 500, "eval_return_mean": 31.5, "train_return_mean": float("nan"),
           "policy_lag": 2.0}
    learner = {"actor_loss": -0.25, "critic_loss": 1.5, "entropy": 0.69, "updates": 500, "device": "cpu",
               "algo": "a2cper", "update_seconds": {"buckets": []}, "weights_version": 50}
    assert tensorboard.scalars_of(row, learner) == {
        "progress/updates": 500.0, "progress/eval_return_mean": 31.5, "progress/policy_lag": 2.0,
        "learner/actor_loss": -0.25, "learner/critic_loss": 1.5, "learner/entropy": 0.69}


def test_the_event_file_reads_back(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    writer = tensorboard.ScalarWriter(tmp_path)
    writer.write({"env_steps": 1000, "eval_return_mean": 10.0}, {"critic_loss": 3.0})
    writer.write({"env_steps": 2000, "eval_return_mean": 20.5}, {"critic_loss": 1.0})
    writer.close()
    acc = EventAccumulator(str(tmp_path))
    acc.Reload()
    assert set(acc.Tags()["scalars"]) == {"progress/eval_return_mean", "learner/critic_loss"}
    got = [(e.step, e.value) for e in acc.Scalars("progress/eval_return_mean")]
    assert got == [(1000, 10.0), (2000, 20.5)]
    assert [e.value for e in acc.Scalars("learner/critic_loss")] == [3.0, 1.0]
    assert not math.isnan(acc.Scalars("learner/critic_loss")[0].wall_time)
