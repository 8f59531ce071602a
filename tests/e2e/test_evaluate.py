"""``python -m a2cper_dist.evaluate`` on a real short run: the eval file, best, video, attention, TensorBoard,
and one-line errors (exit code 2, no traceback) for bad input."""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.trained_runs import make_run

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]


def cli(module: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run([sys.executable, "-m", f"a2cper_dist.{module}", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("evaluate") / "run"
    proc = cli("launch", "--in-process", "--total-env-steps", "1500", "--no-early-stop", "--metrics-port", "0",
               "--tensorboard", "--run-dir", str(path), "--set", "eval.every_env_steps=500", "--set", "eval.episodes=3",
               "--set", "replay.min_size=300")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return path


def eval_files(run_dir, name):
    return sorted(run_dir.glob(f"eval-{name}-*.json"))


def test_evaluate_prints_and_records_the_result(run_dir):
    proc = cli("evaluate", str(run_dir), "--episodes", "4", "--seed", "7")
    assert proc.returncode == 0, proc.stderr
    assert "4 greedy episodes (seeds 7..10): return" in proc.stdout
    latest = sorted((run_dir / "checkpoints").glob("ckpt-*"))[-1].name  # at the budget, or a step past it
    (path,) = eval_files(run_dir, latest)
    doc = json.loads(path.read_text())
    assert doc["episodes"] == 4 and doc["seeds"] == [7, 8, 9, 10] and doc["deterministic"] is True
    assert len(doc["returns"]) == 4 and doc["return_mean"] == pytest.approx(np.mean(doc["returns"]))
    assert f"return {doc['return_mean']:.2f} ± {doc['return_std']:.2f}" in proc.stdout
    assert doc["versions"]["torch"].startswith("2.") and doc["env_id"] == "CartPole-v1"
    assert cli("evaluate", str(run_dir), "--episodes", "4", "--seed", "7").returncode == 0
    assert json.loads(eval_files(run_dir, latest)[-1].read_text())["returns"] == doc["returns"]


def test_best_is_the_highest_evaluation_of_the_run(run_dir):
    with open(run_dir / "progress.csv", newline="") as f:
        evals = [float(r["eval_return_mean"]) for r in csv.DictReader(f)]
    proc = cli("evaluate", str(run_dir), "--checkpoint", "best", "--episodes", "2", "--stochastic")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(eval_files(run_dir, "best")[-1].read_text())
    assert doc["checkpoint_meta"]["eval_return_mean"] == max(evals)
    assert doc["deterministic"] is False


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_video_of_a_cartpole_episode(run_dir, tmp_path, suffix):
    pytest.importorskip("imageio")
    from a2cper_dist.use import video

    out = tmp_path / f"cartpole{suffix}"
    proc = cli("evaluate", str(run_dir), "--episodes", "2", "--video", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(max(run_dir.glob("eval-*.json"), key=lambda p: p.stat().st_mtime).read_text())
    frames = video.read(out)
    steps = doc["lengths"][0]
    assert doc["video"]["frames"] == steps + 1  # the reset frame and one per step
    if suffix == ".mp4":
        assert frames.shape == (steps + 1, 400, 600, 3)
    else:  # a GIF merges consecutive frames that are the same after its 256-colour quantization
        assert frames.shape[1:] == (400, 600, 3) and steps // 2 < len(frames) <= steps + 1
    assert frames[0].std() > 0 and not np.array_equal(frames[0], frames[-1])


def test_attention_figure(run_dir, tmp_path):
    out = tmp_path / "attention.png"
    proc = cli("evaluate", str(run_dir), "--episodes", "2", "--attention", str(out))
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads(max(run_dir.glob("eval-*.json"), key=lambda p: p.stat().st_mtime).read_text())
    att = doc["attention"]
    assert att["features"][2] == "pole angle" and att["states"] == sum(doc["lengths"])
    assert sum(att["key_share"]) == pytest.approx(1.0, abs=1e-3)
    assert np.allclose(np.array(att["mean"]).sum(-1), 1.0, atol=1e-3)  # each query's weights sum to 1
    one = tmp_path / "one.png"
    proc = cli("evaluate", str(run_dir), "--episodes", "1", "--attention", str(one),
               "--attention-state", "0,0.1,0.02,0")
    assert proc.returncode == 0 and one.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", proc.stderr
    drawn = json.loads(max(run_dir.glob("eval-*.json"), key=lambda p: p.stat().st_mtime).read_text())["attention"]
    from a2cper_dist import load_policy

    at_state = load_policy(run_dir).attention(np.array([0, 0.1, 0.02, 0], np.float32))  # [H, F, F]
    assert drawn["states"] == 1 and np.allclose(drawn["mean"], np.round(at_state, 4), atol=1e-4)  # that one state
    assert not np.allclose(drawn["mean"], att["mean"], atol=1e-3)  # not the mean over the visited states


def test_tensorboard_has_the_progress_and_the_losses(run_dir):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"progress/eval_return_mean", "progress/updates", "learner/actor_loss", "learner/critic_loss"} <= tags
    with open(run_dir / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    got = [(e.step, e.value) for e in acc.Scalars("progress/eval_return_mean")]
    assert got == [(int(r["env_steps"]), pytest.approx(float(r["eval_return_mean"]))) for r in rows]


@pytest.fixture(scope="module")
def bad(tmp_path_factory, run_dir):
    root = tmp_path_factory.mktemp("bad")
    make_run(root / "empty", latest=False, best=False)
    make_run(root / "acrobot", "Acrobot-v1")
    make_run(root / "dqn", "CartPole-v1", "dqn")
    make_run(root / "xor", "tests.synthetic_envs:XorOfEight-v0")
    make_run(root / "mlp", extra=("network.encoder=mlp",))
    shutil.copytree(run_dir, root / "damaged", ignore=shutil.ignore_patterns("tensorboard"))
    (ckpt,) = (root / "damaged" / "checkpoints").glob("ckpt-*")
    data = (ckpt / "learner.pt").read_bytes()
    (ckpt / "learner.pt").write_bytes(data[: len(data) // 3])
    best = root / "damaged" / "checkpoints" / "best" / "acting.pt"
    best.write_bytes(best.read_bytes()[:100])
    return root


@pytest.mark.parametrize("args, message", [
    (["{root}/nowhere"], "no config.yaml there"),
    (["{root}/empty"], "no checkpoints in this run directory"),
    (["{root}/empty", "--checkpoint", "best"], "no checkpoints in this run directory"),
    (["{root}/damaged"], "sha256 does not match the manifest"),
    (["{root}/damaged", "--checkpoint", "best"], "sha256 does not match best.json"),
    (["{run}", "--checkpoint", "{root}/acrobot/checkpoints/best"], "a checkpoint of Acrobot-v1 / a2cper, but the run"),
    (["{run}", "--checkpoint", "{root}/dqn/checkpoints/ckpt-000000001234"], "CartPole-v1 / dqn, but the run is"),
    (["{root}/xor", "--video", "{root}/x.gif", "--trust-env-module"], "has no rgb_array rendering"),
    (["{root}/xor", "--video", "{root}/x.gif"], "imports module 'tests.synthetic_envs', which runs its code"),
    (["{run}", "--video", "{root}/x.avi"], "must end in .gif or .mp4"),
    (["{root}/mlp", "--attention", "{root}/a.png"], "no attention encoder"),
    (["{run}", "--attention", "{root}/a.png", "--attention-state", "1,2"], "has 2 values"),
    (["{run}", "--episodes", "0"], "--episodes must be >= 1"),
])
def test_bad_input_is_one_line_and_exit_code_2(bad, run_dir, args, message, capsys):
    from a2cper_dist.use import evaluate

    argv = [a.format(root=bad, run=run_dir) for a in args]
    if args[0] in ("{root}/empty", "{root}/xor"):  # through the real CLI; the others call its main() (the same code)
        proc = cli("evaluate", *argv)
        code, err = proc.returncode, proc.stderr
    else:
        code, err = evaluate.main(argv), capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    assert message in lines[0]
