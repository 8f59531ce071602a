"""``bench.run``'s image rows: the update and the learner's memory at an image observation beside the mlp encoder
(the image flattened), the replay's bytes per transition (uint8 against the float32 rows images, and Dicts with
an image part, had before; a Dict with a real part as its packed rows), and
one EnvWorker's env steps/s on an image env beside CartPole, all in one run.

    python -m bench.images              # these rows alone, JSON in bench/results/ (bench.run includes them)
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import numpy as np
import torch

from a2cper_dist.nn.features import Features, Image
from a2cper_dist.runtime.types import SampledBatch, TransitionBatch
from bench.run import BENCH_DIR, NUM_ACTIONS, Report, Timing, cfg_with, interleaved_rates, random_transitions

IMAGES = {"10x10x4": Image(10, 10, 4, "hwc", 1.0), "24x24x3": Image(24, 24, 3, "hwc", 1 / 255)}
"""MinAtar's grid (bools) and a small RGB frame."""
IMAGE_ENV = "tests.synthetic_envs:MarkedCell-v0"
"""A 10x10x2 uint8 image env whose step is as cheap as CartPole's (the rows then show the acting's cost)."""


def camera_and_joints() -> Features:
    """A robot's 84x84x3 camera frame beside 7 joint angles: a float32 row whose image columns the replay keeps as
    uint8 (``replay/rows.PackedRows``)."""
    import gymnasium as gym

    from a2cper_dist.runtime.envs import ObsEncoder

    return ObsEncoder(gym.spaces.Dict({"camera": gym.spaces.Box(0, 255, (84, 84, 3), np.uint8),
                                       "joints": gym.spaces.Box(-np.pi, np.pi, (7,), np.float32)})).dim


def stored_bytes_per_transition(f: int, obs_type: type | None = None, capacity: int = 256) -> float:
    """Bytes a ``PrioritizedReplay`` allocates per slot for these features (its arrays, generations and tree)."""
    from a2cper_dist.config import ReplayConfig
    from a2cper_dist.replay.prioritized import PrioritizedReplay

    replay = PrioritizedReplay(ReplayConfig(capacity=capacity, min_size=1), f, NUM_ACTIONS, 32, 1.0, 1000,
                               obs_type=obs_type)
    return (sum(a.nbytes for a in replay.storage) + replay.generation.nbytes + replay.tree.nodes.nbytes) / capacity


def sample_to_tensors(f: int, obs_type: type | None, timing: Timing,
                      capacity: int = 2048) -> tuple[float, float, int, float]:
    """One learner request (``batches_per_call`` batches of ``batch_size``) from a full replay: the replay's
    milliseconds to sample it, the learner's to make its float32 tensors (``Learner._tensors``, the packed rows'
    unpack included), the bytes of its observations as the replay hands them out (what Ray's object store
    copies between the two), and the milliseconds of ``torch.tensor`` copies of the same batch (what
    ``_tensors`` did before 25 Dec)."""
    from a2cper_dist.config import ReplayConfig
    from a2cper_dist.replay.prioritized import PrioritizedReplay
    from a2cper_dist.runtime.learner import Learner

    cfg = cfg_with("learner.compile=eager")
    replay = PrioritizedReplay(ReplayConfig(capacity=capacity, min_size=1), f, NUM_ACTIONS, cfg.learner.batch_size,
                               1.0, 10 ** 9, obs_type=obs_type)
    rng = np.random.default_rng(0)
    rows = rng.integers(0, 256, (capacity, int(f))).astype(np.float32)  # the joints' columns: any floats will do
    replay.add(TransitionBatch(rows, np.zeros(capacity, np.int64), np.zeros(capacity, np.float32), rows,
                               np.ones(capacity, np.float32), np.zeros(capacity, np.float32),
                               np.full((capacity, NUM_ACTIONS), 1.0 / NUM_ACTIONS, np.float32)))
    learner = Learner(cfg, f, NUM_ACTIONS)
    k = cfg.learner.batches_per_call
    sent = replay.sample(k).data
    replay_ms = 1000.0 / timing.rate(lambda: replay.sample(k))
    learner_ms = 1000.0 / timing.rate(lambda: learner._tensors(sent))
    torch_ms = 1000.0 / timing.rate(lambda: [torch.tensor(a) for a in sent])
    return replay_ms, learner_ms, int(sent.obs.nbytes + sent.next_obs.nbytes), torch_ms


def minigrid_dict() -> Features:
    """MiniGrid's ``image`` and ``direction`` as the encoder lays them out."""
    import gymnasium as gym

    from a2cper_dist.runtime.envs import ObsEncoder

    return ObsEncoder(gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (7, 7, 3), np.uint8),
                                       "direction": gym.spaces.Discrete(4)})).dim


def features(name: str) -> Features:
    image = IMAGES[name]
    return Features(image.height * image.width * image.channels, image=image)


def image_learner(name: str, encoder: str) -> tuple[Any, SampledBatch]:
    """A default learner at the image ``name``, and a random uint8 batch for it."""
    from a2cper_dist.runtime.learner import Learner

    cfg = cfg_with(f"network.encoder={encoder}", "learner.device=cpu")
    k, b = cfg.learner.batches_per_call, cfg.learner.batch_size
    f = features(name)
    flat = random_transitions(np.random.default_rng(1), k * b)
    rng = np.random.default_rng(2)
    high = round(1 / f.image.scale) + 1
    obs = {"obs": rng.integers(0, high, (k * b, f), dtype=np.uint8),
           "next_obs": rng.integers(0, high, (k * b, f), dtype=np.uint8)}
    data = TransitionBatch(*(a.reshape(k, b, *a.shape[1:])
                             for a in (obs.get(n, a) for n, a in zip(TransitionBatch._fields, flat))))
    idx = np.arange(k * b, dtype=np.int64).reshape(k, b)
    return Learner(cfg, obs_dim=f, num_actions=NUM_ACTIONS), SampledBatch(data, idx, idx.copy(),
                                                                         np.ones((k, b), np.float32))


def image_child(name: str, encoder: str, calls: int) -> None:
    """In a fresh process: the learner's peak memory over ``calls`` update calls and its token count, as JSON."""
    from bench.run import peak_update_bytes

    used, learner = peak_update_bytes(lambda: image_learner(name, encoder), calls)
    stem = learner.algo.actor.encoder.tokens if encoder == "attention" else None
    print(json.dumps({"bytes": used,
                      "tokens": stem.grid[0] * stem.grid[1] if stem is not None else 0,
                      "patch": stem.patch if stem is not None else 0}))


def image_memory(name: str, encoder: str, calls: int) -> dict[str, Any]:
    code = f"from bench.images import image_child; image_child({name!r}, {encoder!r}, {calls})"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=BENCH_DIR.parent, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def worker_rate(env_id: str, width: int, timing: Timing) -> float:
    """Env steps per second of one EnvWorker (step + take_chunks), its actor the default attention."""
    from a2cper_dist.runtime.worker import EnvWorker

    worker = EnvWorker(cfg_with(f"run.env_id={env_id}", f"worker.envs_per_worker={width}"), 0)

    def step() -> None:
        worker.step()
        worker.take_chunks()

    try:
        return timing.rate(step, width)
    finally:
        worker.close()


def bench_images(report: Report, timing: Timing) -> dict[str, Any]:
    """The image rows; returns what they measured (for the JSON)."""
    from a2cper_dist.nn.policy import replay_bytes_per_transition

    torch.set_num_threads(1)
    keys = [(name, enc) for name in IMAGES for enc in ("attention", "mlp")]
    rates = interleaved_rates({key: image_learner(*key) for key in keys}, timing)
    measured = {key: {**image_memory(*key, calls=max(2, timing.warmup)), "rate": rates[key]} for key in keys}
    b = cfg_with().learner.batch_size
    for name in IMAGES:
        att, mlp = measured[(name, "attention")], measured[(name, "mlp")]
        shape = f"conv stem, {att['patch']}x{att['patch']} patches, {att['tokens']} tokens"
        report.add("images", f"update, {name} uint8, attention ({shape}), B={b}", 1000.0 / att["rate"], "ms/update",
                   1000.0 / mlp["rate"], "mlp encoder (flattened), same image")
        report.add("images", f"learner memory, {name}, attention ({shape})", att["bytes"] / 2 ** 20, "MiB",
                   mlp["bytes"] / 2 ** 20, "mlp encoder, same image", note="peak resident memory over the process's")
    per_transition = {}
    for name in IMAGES:
        f = features(name)
        now, before = replay_bytes_per_transition(f, NUM_ACTIONS), replay_bytes_per_transition(int(f), NUM_ACTIONS)
        per_transition[name] = {"uint8": now, "float32": before}
        report.add("images", f"replay bytes per transition, {name}", now, "bytes", before,
                   "the same image as float32 rows (before)", note="obs + next_obs + mu + 6 scalars")
    f = minigrid_dict()  # a Dict's rows are uint8 too when every part fits (features.obs_dtype)
    now, before = replay_bytes_per_transition(f, NUM_ACTIONS), replay_bytes_per_transition(int(f), NUM_ACTIONS)
    per_transition["minigrid-dict"] = {"uint8": now, "float32": before}
    report.add("images", "replay bytes per transition, Dict of a 7x7x3 image and a Discrete(4) (MiniGrid's)", now,
               "bytes", before, "the same Dict as float32 rows (before)", note="obs + next_obs + mu + 6 scalars")
    f = camera_and_joints()  # a float32 row: the camera's columns stored as uint8 beside the angles' float bytes
    now, before = stored_bytes_per_transition(f), stored_bytes_per_transition(f, np.float32)
    per_transition["camera-joints-dict"] = {"packed": now, "float32": before}
    report.add("images", "replay bytes per transition, Dict of an 84x84x3 camera and 7 joint angles (stored)", now,
               "bytes", before, "the same Dict as float32 rows (before)", note="the replay's arrays per slot")
    rounds: dict[str, list[tuple[float, float, int, float]]] = {"packed": [], "float32": []}
    for _ in range(3):  # in turn, so that a busy machine slows both alike
        for key, obs_type in (("packed", None), ("float32", np.float32)):
            rounds[key].append(sample_to_tensors(f, obs_type, timing))
    (replay_ms, learner_ms, sent, _), (replay_whole, learner_whole, sent_whole, torch_whole) = (
        tuple(float(np.median([r[i] for r in rounds[key]])) for i in range(4)) for key in ("packed", "float32"))
    what = "camera and joints Dict, a learner request (4 x 128)"
    report.add("images", f"replay: sample, {what}, packed rows", replay_ms, "ms/request", replay_whole,
               "the same Dict as float32 rows", note="the replay actor's share")
    report.add("images", f"learner: tensors and unpack, {what}, packed rows", learner_ms, "ms/request",
               learner_whole, "the same Dict as float32 rows", note="the learner's share")
    report.add("images", f"learner: tensors, {what}, float32 rows, numpy copies", learner_whole, "ms/request",
               torch_whole, "torch.tensor copies (before)", note="the learner's share")
    report.add("images", f"bytes of its observations, {what}, packed", sent, "bytes", sent_whole,
               "the same Dict as float32 rows", note="obs + next_obs, replay to learner")
    per_transition["camera-joints-request"] = {"replay_ms": replay_ms, "learner_ms": learner_ms, "bytes": sent,
                                               "replay_ms_float32": replay_whole, "learner_ms_float32": learner_whole,
                                               "bytes_float32": sent_whole, "torch_tensor_ms_float32": torch_whole}
    width = 4
    image_rate, cartpole_rate = worker_rate(IMAGE_ENV, width, timing), worker_rate("CartPole-v1", width, timing)
    report.add("images", f"EnvWorker, MarkedCell-v0 (10x10x2 uint8) x{width}, attention (conv stem)", image_rate,
               "env steps/s", cartpole_rate, f"EnvWorker, CartPole-v1 x{width}, attention", note="one worker")
    return {"updates": {f"{n}/{e}": v for (n, e), v in measured.items()}, "replay_bytes": per_transition,
            "worker": {"image": image_rate, "cartpole": cartpole_rate}}


def main() -> int:
    import time

    from bench.run import table

    report = Report()
    timing = Timing(1.5, 3, 5)
    measured = bench_images(report, timing)
    out = BENCH_DIR / "results" / f"images-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.write_text(json.dumps({"argv": sys.argv[1:], "timing": vars(timing), "rows": report.rows,
                               "images": measured}, indent=2) + "\n")
    print(table(report.rows))
    print(f"\nratio = value / reference. JSON: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
