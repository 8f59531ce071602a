"""A Dict observation trains: CueAndSign-v0 (tests/synthetic_envs.py), whose right action only the combination of its
two parts says (a Discrete ``cue`` and a Box ``x``: act 1 when ``x[0] > 0`` equals ``cue == 1``).

Baselines over 500 episodes of 20 steps (measured 2026-12-20): random acting 9.97 ± 2.31, the best policy of the
cue alone (a = cue) 10.08 ± 2.31, of x alone (a = [x[0] > 0]) 10.19 ± 2.19, the rule 20. Anything well above 10
uses both parts together. After this short fixed-seed in-process run (4,000 env steps, gamma 0.5 as for the other
contextual bandits here) the greedy mean over 10 episodes was 15.8 with the attention encoder (the rule for
cue 1, action 0 for cue 0: 75% of random states right; 15.8 still after 8,000 env steps) and 19.8 with the mlp
encoder. On Ray (``launch --workers 2``, gamma 0.5) the attention encoder reached 19.8, the threshold 19, at the
first evaluation, 1,512 env steps (all measured 2026-12-20).
"""

import numpy as np
import pytest

from a2cper_dist.use.api import load_policy, train
from tests.synthetic_envs import CUE_FEATURES

pytestmark = pytest.mark.learning


@pytest.mark.parametrize("encoder", ["attention", "mlp"])
def test_a_dict_observation_is_learned_from_both_of_its_parts(tmp_path, encoder):
    summary = train("tests.synthetic_envs:CueAndSign-v0", workers=2, run_dir=tmp_path / "run", in_process=True,
                    seed=0, total_env_steps=4000, early_stop=False, eval={"episodes": 10, "every_env_steps": 1000},
                    replay={"min_size": 500}, learner={"gamma": 0.5}, network={"encoder": encoder},
                    echo=lambda line: None)
    assert summary["eval_return_mean"] >= 14.0  # either part alone: 10 of 20
    policy = load_policy(summary["run_dir"])
    rng = np.random.default_rng(1)
    obs = {"cue": rng.integers(0, 2, 2000), "x": rng.uniform(-1, 1, (2000, CUE_FEATURES)).astype(np.float32)}
    right = (obs["x"][:, 0] > 0) == (obs["cue"] == 1)
    assert (policy.act(obs) == right).mean() > 0.7  # either part alone: 0.5
