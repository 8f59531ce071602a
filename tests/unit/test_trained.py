"""Loading a trained agent (trained.py, the best checkpoint in checkpoint.py) and acting with it. No Ray."""

import io
import json
import pickle

import numpy as np
import pytest
import torch

from a2cper_dist.persist.checkpoint import CheckpointError, read_acting
from a2cper_dist.use import trained
from a2cper_dist.use.api import load_policy
from tests.trained_runs import make_run


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("run") / "cartpole")


def states(n=1000, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.normal(size=(n, 4)) * np.array([1.0, 1.0, 0.2, 1.0])).astype(np.float32)


def test_latest_and_best_hold_the_acting_network(run):
    path, learner = run
    want = learner.algo.acting.state_dict()
    for which in ("latest", "best"):
        loaded = trained.load(path, which)
        got = loaded.network.state_dict()
        assert set(got) == set(want)
        assert all(torch.equal(got[k], want[k]) for k in want), which
        assert loaded.cfg.run.env_id == "CartPole-v1"
    assert trained.locate(path, "latest").name == "ckpt-000000001234"
    assert trained.locate(path, "best") == path / "checkpoints" / "best" / "acting.pt"
    assert trained.load(path, "best").meta["eval_return_mean"] == 42.0


def test_act_takes_one_observation_or_a_batch(run):
    policy = load_policy(run[0])
    x = states()
    with torch.no_grad():
        want = policy.network(torch.from_numpy(x)).argmax(-1).numpy()
    batch = policy.act(x)
    assert batch.shape == (1000,) and batch.dtype == np.int64
    assert np.array_equal(batch, want)
    assert 0.1 < want.mean() < 0.9  # the actions depend on the state
    single = policy.act(x[3])
    assert isinstance(single, int) and single == want[3]
    assert policy.probs(x[3]).shape == (2,) and policy.probs(x[:5]).shape == (5, 2)
    assert policy.attention(x[3]).shape == (4, 4, 4) and policy.attention(x[:7]).shape == (7, 4, 4, 4)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        policy.act(np.zeros(3))


def test_stochastic_acting_samples_the_policy(run):
    policy = load_policy(run[0], seed=1)
    x = np.repeat(states(1)[:1], 4000, axis=0)
    p = policy.probs(x[0])
    sampled = policy.act(x, deterministic=False)
    assert abs(sampled.mean() - p[1]) < 0.03


def test_discrete_observations_and_action_start(tmp_path):
    path, _ = make_run(tmp_path / "frozen", "FrozenLake-v1", extra=("network.encoder=mlp",))
    policy = load_policy(path)
    assert isinstance(policy.act(3), int)
    assert policy.act(np.array([0, 5, 15])).shape == (3,)


def test_a_run_dir_without_checkpoints_says_so(tmp_path):
    path, _ = make_run(tmp_path / "none", latest=False, best=False)
    with pytest.raises(CheckpointError, match="no checkpoints in this run directory"):
        trained.load(path)
    path, _ = make_run(tmp_path / "nobest", best=False)
    with pytest.raises(CheckpointError, match="no best checkpoint"):
        trained.load(path, "best")
    with pytest.raises(CheckpointError, match="no such file"):
        trained.load(tmp_path / "missing")


def test_another_env_or_algorithm_is_refused(tmp_path, run):
    cartpole = trained.run_config(run[0])
    acrobot, _ = make_run(tmp_path / "acrobot", "Acrobot-v1")
    dqn, _ = make_run(tmp_path / "dqn", "CartPole-v1", "dqn")
    for other in (acrobot, dqn):
        for which in ("latest", "best"):
            with pytest.raises(CheckpointError, match="but the run is CartPole-v1 / a2cper"):
                trained.load(trained.locate(other, which), expect=cartpole)
    loaded = trained.load(dqn, "best")  # a DQN acts with its Q-network
    assert loaded.network.out.out_features == 2


def test_damaged_best_checkpoints_are_refused(tmp_path):
    path, _ = make_run(tmp_path / "damaged")
    acting = path / "checkpoints" / "best" / "acting.pt"
    data = acting.read_bytes()
    acting.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="sha256 does not match best.json"):
        trained.load(path, "best")
    (path / "checkpoints" / "best" / "best.json").unlink()
    with pytest.raises(CheckpointError, match="not a loadable acting network"):
        trained.load(path, "best")


class Payload:
    def __reduce__(self):
        return (exec, ("import pathlib; pathlib.Path('PWNED').write_text('ran')",))


def test_a_pickle_payload_never_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    buf = io.BytesIO()
    torch.save({"kind": "a2cper-acting", "schema": 1, "meta": {}, "state_dict": {}, "x": Payload()}, buf)
    (tmp_path / "acting.pt").write_bytes(buf.getvalue())
    (tmp_path / "plain.pt").write_bytes(pickle.dumps(Payload()))
    for name in ("acting.pt", "plain.pt"):
        with pytest.raises(CheckpointError, match="not a loadable acting network"):
            read_acting(tmp_path / name)
    assert not (tmp_path / "PWNED").exists()


def test_the_driver_keeps_the_best_evaluation(tmp_path):
    from a2cper_dist import config as config_mod
    from a2cper_dist.nn.policy import build_actor, state_to_numpy
    from a2cper_dist.runtime.driver import Driver
    from a2cper_dist.runtime.envs import check_env
    from a2cper_dist.runtime.types import Weights
    from a2cper_dist.use.episodes import EvalResult

    cfg = config_mod.load(None, ["eval.episodes=1"])
    driver = Driver(cfg, check_env("CartPole-v1"), tmp_path, echo=lambda s: None)
    best = tmp_path / "checkpoints" / "best" / "best.json"
    for i, mean in enumerate([10.0, 30.0, 20.0, 30.0, 50.0]):
        torch.manual_seed(i)
        weights = Weights(i + 1, 10 * i, state_to_numpy(build_actor(cfg.network, 4, 2)))
        driver.state["env_steps"] = 100 * i
        driver._keep_best(weights, EvalResult(mean, 0.0, [mean], [1]))
        saved = json.loads(best.read_text())
        expect_i = {0: 0, 1: 1, 2: 1, 3: 1, 4: 4}[i]
        assert saved["eval_return_mean"] == [10.0, 30.0, 20.0, 30.0, 50.0][expect_i]
        assert saved["env_steps"] == 100 * expect_i and saved["weights_version"] == expect_i + 1
    loaded = read_acting(best.parent)
    assert torch.equal(loaded.state["out.weight"], torch.tensor(weights.state["out.weight"]))
    off = Driver(config_mod.load(None, ["checkpoint.every_seconds=0"]), check_env("CartPole-v1"), tmp_path / "off",
                 echo=lambda s: None)
    off._keep_best(weights, EvalResult(1.0, 0.0, [1.0], [1]))
    assert not (tmp_path / "off" / "checkpoints").exists()
