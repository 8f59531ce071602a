"""An image agent: the conv stem's attention learns what an image shows wherever it is (tests/synthetic_envs.py:
MarkedCell-v0, a domino lying or standing anywhere on a 10x10 grid, with noise), where flat features do not.

Measured 2026-12-20 with these settings and seed (2,000 env steps, in-process, greedy mean of 10 episodes of 20
steps; random acting: 10 of 20; tests/synthetic_envs.py on the same settings through ``train``): the conv stem
20.0 (10.2 after 1,000); the same image as 200 flat float features in 8 grouped tokens (the encoder images had
before, measured at the commit before them) 10.6; ``network.encoder=mlp`` on the flattened image 12.7 (12.3 after
1,000). The threshold, 17, is out of reach of all three but the stem.
"""

import numpy as np
import pytest

from a2cper_dist.use.api import load_policy, train

pytestmark = pytest.mark.learning

ENV = "tests.synthetic_envs:MarkedCell-v0"


def _train(env: str, tmp_path, total_env_steps: int) -> dict:
    return train(env, workers=2, run_dir=tmp_path / "run", in_process=True, seed=0, total_env_steps=total_env_steps,
                 early_stop=False, eval={"episodes": 10, "every_env_steps": 1000}, replay={"min_size": 500},
                 learner={"gamma": 0.5}, echo=lambda line: None)


def _dominoes() -> np.ndarray:
    """Four frames: a domino lying, standing, lying, standing, in the middle of the grid."""
    frames = np.zeros((4, 10, 10, 2), np.uint8)
    frames[[0, 2], 4, 4:6, 0] = 255
    frames[[1, 3], 4:6, 4, 0] = 255
    return frames


def test_the_conv_stem_learns_a_dominos_orientation_wherever_it_lies(tmp_path):
    summary = _train(ENV, tmp_path, 2000)
    assert summary["eval_return_mean"] >= 17.0
    policy = load_policy(summary["run_dir"], env_id=ENV)
    frames = np.zeros((2, 10, 10, 2), np.uint8)
    frames[0, 4, 4:6, 0] = 255  # lying
    frames[1, 4:6, 4, 0] = 255  # standing
    assert policy.act(frames).tolist() == [0, 1]
    assert policy.attention(frames).shape == (2, 4, 25, 25)  # 25 cells of 2x2, 4 heads


def test_an_image_beside_a_cue_is_read_through_its_stem(tmp_path):
    """MarkedCellAndCue-v0: a Dict of the same frame and a coin that flips the rewarded action. The frame part gets a
    stem of its own (its cells are tokens beside the cue's), and the attention weighs the two. Measured 2026-12-21
    with these settings: 20.0 after 2,000 env steps; ``network.encoder=mlp`` (the frame as flat features, as a Dict's
    image was to every encoder before) 9.9 after 3,000, as random acting."""
    env = "tests.synthetic_envs:MarkedCellAndCue-v0"
    summary = _train(env, tmp_path, 2000)
    assert summary["eval_return_mean"] >= 17.0  # either part alone: 10 of 20
    policy = load_policy(summary["run_dir"], env_id=env)
    frames = _dominoes()  # lying, standing, lying, standing
    assert policy.act({"cue": np.array([0, 0, 1, 1]), "frame": frames}).tolist() == [0, 1, 1, 0]
    assert policy.attention({"cue": np.zeros(4, np.int64), "frame": frames}).shape == (4, 4, 26, 26)  # cue + 25 cells


def test_an_image_beside_a_real_valued_cue_learns_through_the_replays_packed_rows(tmp_path):
    """MarkedCellAndSign-v0: the same frame beside a float whose sign flips the rewarded action. The row is float32,
    and the replay stores the frame's 200 columns as uint8 beside the cue's float (``replay/rows.PackedRows``: 204
    bytes a row, not 804); the learner reads the rows back as the floats they were. Measured 2026-12-25 with these
    settings: 18.0 after 3,000 env steps (15.0 after 2,000); with the replay's rows stored whole as float32, the
    same in-process run gives 18.0 too: packing changes no value the learner reads."""
    env = "tests.synthetic_envs:MarkedCellAndSign-v0"
    summary = _train(env, tmp_path, 3000)
    assert summary["eval_return_mean"] >= 16.0  # either part alone: 10 of 20
    policy = load_policy(summary["run_dir"], env_id=env)
    frames = _dominoes()  # lying, standing, lying, standing
    signs = np.array([[0.7], [0.7], [-0.7], [-0.7]], np.float32)
    assert policy.act({"frame": frames, "sign": signs}).tolist() == [0, 1, 1, 0]
