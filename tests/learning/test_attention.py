"""A trained actor's attention lands on the features that matter (tests/synthetic_envs.py: XorOfEight-v0), and on
the groups of features that matter in a wide observation (WideSparse-v0, 64 features in 8 tokens of 8).

Only features 2 and 5 of 8 decide the rewarded action, and only together (the sign of their
product). A uniform attention would give them 2/8 = 25% of all attention weight. After a short
fixed-seed in-process run (4,000 env steps, about 25 s), they got 0.25 and 0.31 of it (57%
together), the two largest shares of the eight, and one head put 68% of its attention on them
(measured 2026-12-15, with the SeedSequence seeds and the shared data loop; at 3,000 env steps,
where the earlier seeds got 54%, these got 47%).
"""

import numpy as np
import pytest

from a2cper_dist.use import attention_map
from a2cper_dist.use.api import load_policy, train
from tests.synthetic_envs import NUM_FEATURES, RELEVANT, WIDE_FEATURES, WIDE_RELEVANT

pytestmark = pytest.mark.learning


def test_attention_lands_on_the_two_features_that_matter(tmp_path):
    summary = train("tests.synthetic_envs:XorOfEight-v0", workers=2, run_dir=tmp_path / "run", in_process=True,
                    seed=0, total_env_steps=4000, early_stop=False, eval={"episodes": 10, "every_env_steps": 1000},
                    replay={"min_size": 500}, echo=lambda line: None)
    assert summary["eval_return_mean"] >= 13.0  # it learned something (random acting: 10 of 20)
    policy = load_policy(summary["run_dir"])
    obs = np.random.default_rng(1).uniform(-1, 1, (2000, NUM_FEATURES)).astype(np.float32)
    mean = attention_map.mean_attention(policy.attention(obs))  # [H, F, F]
    share = attention_map.key_share(mean)
    relevant = share[list(RELEVANT)].sum()
    assert set(np.argsort(-share)[:2]) == set(RELEVANT), share
    assert relevant > 0.5, share  # most of all the attention, against 0.25 for uniform weights
    per_head = mean[:, :, list(RELEVANT)].sum(axis=(1, 2)) / NUM_FEATURES
    assert per_head.max() > 0.6, per_head


def test_a_wide_observation_is_solved_with_attention_on_the_groups_that_matter(tmp_path):
    """64 features, 2 of which decide the rewarded action (features 10 and 41: groups 1 and 5 of 8 at the default
    network.max_tokens). Each step is a fresh draw (a contextual bandit), so a short horizon (gamma 0.5) is the
    env's own setting: with the default 0.99 the returns of the next 19 steps drown the one that the action decides
    (14.4 of 20 after 10,000 env steps, measured). Measured 2026-12-16 with this seed: greedy mean 18.9 after 2,000
    env steps, 19.2 after 4,000 (the threshold is 19); after 8,000, 96.5% of random states acted on rightly and
    0.30 + 0.29 of all attention on groups 1 and 5 (0.25 for uniform weights)."""
    summary = train("tests.synthetic_envs:WideSparse-v0", workers=2, run_dir=tmp_path / "run", in_process=True,
                    seed=0, total_env_steps=4000, early_stop=False, eval={"episodes": 10, "every_env_steps": 2000},
                    replay={"min_size": 500}, learner={"gamma": 0.5}, echo=lambda line: None)
    assert summary["eval_return_mean"] >= 18.0  # random acting: 10 of 20
    policy = load_policy(summary["run_dir"])
    obs = np.random.default_rng(1).uniform(-1, 1, (2000, WIDE_FEATURES)).astype(np.float32)
    mean = attention_map.mean_attention(policy.attention(obs))  # [H, T, T]: 8 tokens of 8 features
    assert mean.shape[-1] == 8
    share = attention_map.key_share(mean)
    groups = {f // 8 for f in WIDE_RELEVANT}
    assert set(np.argsort(-share)[:2]) == groups, share
    assert share[list(groups)].sum() > 0.4, share
