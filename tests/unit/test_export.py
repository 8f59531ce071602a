"""export.py: the ONNX file gives the package's greedy actions on 1,000 states, without the package."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from a2cper_dist.use import export, trained
from a2cper_dist.use.api import load_policy
from tests.trained_runs import make_run


@pytest.mark.parametrize("env_id, algo", [("CartPole-v1", "a2cper"), ("Acrobot-v1", "dqn")])
def test_onnx_gives_the_same_actions_on_1000_states(tmp_path, env_id, algo):
    run, _ = make_run(tmp_path / "run", env_id, algo)
    path = export.export_onnx(trained.load(run), tmp_path / "actor.onnx")
    policy = load_policy(run)
    rng = np.random.default_rng(0)
    low, high = policy.observation_space.low, policy.observation_space.high
    obs = rng.uniform(np.maximum(low, -3), np.minimum(high, 3), (1000, *low.shape)).astype(np.float32)
    want = policy.act(obs)
    assert len(set(want.tolist())) > 1  # the states ask for different actions
    assert np.array_equal(export.onnx_actions(path, obs.reshape(1000, -1)) + policy.info.action_start, want)
    assert np.array_equal(export.onnx_actions(path, obs[:1].reshape(1, -1)), want[:1])  # any batch size
    # and in a process that never imports this package
    code = ("import sys, json, numpy as np, onnxruntime as ort\n"
            "s = ort.InferenceSession(sys.argv[1], providers=['CPUExecutionProvider'])\n"
            "x = np.load(sys.argv[2])\n"
            "print(json.dumps(s.run(None, {'obs': x})[0].argmax(-1).tolist()))\n"
            "assert 'a2cper_dist' not in sys.modules and 'torch' not in sys.modules")
    np.save(tmp_path / "obs.npy", obs.reshape(1000, -1))
    out = subprocess.run([sys.executable, "-c", code, str(path), str(tmp_path / "obs.npy")], capture_output=True,
                         text=True, check=True, cwd=tmp_path)
    assert json.loads(out.stdout) == want.tolist()


def test_the_file_names_its_env_and_output(tmp_path):
    import onnx

    run, _ = make_run(tmp_path / "run", "Acrobot-v1", "dqn")
    path = export.export_onnx(trained.load(run, "best"), tmp_path / "q.onnx")
    model = onnx.load(str(path))
    props = {p.key: p.value for p in model.metadata_props}
    assert props["env_id"] == "Acrobot-v1" and props["algo"] == "dqn" and props["num_features"] == "6"
    assert [o.name for o in model.graph.output] == ["q_values"]
    assert props["checkpoint"].endswith("acting.pt")


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert export.main([str(tmp_path / "nothing"), str(tmp_path / "a.onnx")]) == 2
    run, _ = make_run(tmp_path / "run")
    assert export.main([str(run), str(tmp_path / "a.txt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: ") for line in err)
    assert "must end in .onnx" in err[1]


@pytest.mark.parametrize("env_id, encoder", [("Taxi-v4", "attention"), ("FrozenLake-v1", "mlp")])
def test_a_discrete_observation_exports_as_its_embedding(tmp_path, env_id, encoder):
    """A Discrete state is one categorical feature (its row of the embedding table): the file takes it as [B, 1]."""
    run, _ = make_run(tmp_path / "run", env_id, extra=(f"network.encoder={encoder}",))
    loaded = trained.load(run)
    path = export.export_onnx(loaded, tmp_path / "actor.onnx")
    policy = load_policy(run)
    states = np.arange(policy.observation_space.n)
    features = loaded.info.encoder(states)
    assert features.shape == (len(states), 1)
    want = policy.act(states)
    assert len(set(want.tolist())) > 1
    assert np.array_equal(export.onnx_actions(path, features) + policy.info.action_start, want)


def test_a_dict_observation_exports_as_its_parts_side_by_side(tmp_path):
    import gymnasium as gym
    import onnx

    import tests.synthetic_envs  # noqa: F401  (registers the env)

    run, _ = make_run(tmp_path / "run", "tests.synthetic_envs:CueAndSign-v0", seed=2)  # a seed whose actions vary
    loaded = trained.load(run)
    path = export.export_onnx(loaded, tmp_path / "actor.onnx")
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert json.loads(props["observation_parts"]) == [
        {"key": "cue", "offset": 0, "width": 1, "cardinalities": [2]},
        {"key": "x", "offset": 1, "width": 4, "cardinalities": []}]
    env = gym.make("CueAndSign-v0")
    obs = [env.reset(seed=i)[0] for i in range(200)]
    want = load_policy(run).act({"cue": np.array([o["cue"] for o in obs]), "x": np.stack([o["x"] for o in obs])})
    assert len(set(want.tolist())) > 1
    assert np.array_equal(export.onnx_actions(path, loaded.info.encoder.encode_list(obs)), want)


def test_an_image_policy_exports_with_uint8_rows_and_the_graph_scales_them(tmp_path):
    env_id = "tests.synthetic_envs:MarkedCell-v0"
    run, _ = make_run(tmp_path / "run", env_id, "a2cper")
    path = export.export_onnx(trained.load(run, env_id=env_id), tmp_path / "actor.onnx")
    policy = load_policy(run, env_id=env_id)
    rng = np.random.default_rng(0)
    frames = (rng.random((300, 10, 10, 2)) < rng.random((300, 1, 1, 1))).astype(np.uint8) * 255  # any density
    want = policy.act(frames)
    assert len(set(want.tolist())) > 1
    import onnxruntime

    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert session.get_inputs()[0].type == "tensor(uint8)"
    assert np.array_equal(export.onnx_actions(path, frames.reshape(300, -1)), want)
