"""The MinAtar paper's DQN (Young & Tian 2019, arXiv:1903.03176), written here from its published settings, on the
env our MinAtar config runs, for a fixed number of frames.

    python bench/peers/minatar_dqn.py --frames 150000 --seed 0 --out bench/results/minatar-paper-dqn-seed0.json

The settings are those the paper's appendix and its ``examples/dqn.py`` give (this file shares no code with it):
one 3x3 conv of 16 channels, a hidden layer of 128, a Q-value per action; a replay of the last 100k frames, uniform,
batches of 32, one update per frame once 5k frames of random play are stored; the target network copied every
1,000 frames; epsilon 1 -> 0.1 over the 100k frames after those 5k; Huber loss, gamma 0.99; centered RMSProp with
step size 2.5e-4, squared-gradient momentum 0.95, gradient momentum 0.95 and minimum squared gradient 0.01. The
env is ``MinAtar/Breakout-v1`` through gymnasium (the minimal action set, 3 actions, where the paper's runs used
all 6; MinAtar's sticky actions 0.1), as ``configs/minatar-breakout.yaml`` trains on.

Recorded, as our runs are: every training episode's return (epsilon-greedy, the figure the paper plots: the
average return of the training episodes against frames) and, every ``--eval-every`` frames, a greedy evaluation of
``--eval-episodes`` episodes. JSON: the settings, the curve, the evaluations, frames/s and updates/s.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

REPO = Path(__file__).resolve().parents[2]
SETTINGS = {"batch_size": 32, "replay_size": 100_000, "target_every_frames": 1_000, "train_every_frames": 1,
            "replay_start_frames": 5_000, "epsilon_frames": 100_000, "epsilon_end": 0.1, "step_size": 2.5e-4,
            "grad_momentum": 0.95, "squared_grad_momentum": 0.95, "min_squared_grad": 0.01, "gamma": 0.99}


class QNet(nn.Module):
    def __init__(self, channels: int, actions: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, 16, kernel_size=3, stride=1)
        self.hidden = nn.Linear(8 * 8 * 16, 128)
        self.out = nn.Linear(128, actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.conv(x))
        return self.out(F.relu(self.hidden(x.flatten(1))))


def to_chw(obs: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.moveaxis(np.asarray(obs, np.float32), -1, 0))


def greedy_return(env, net: QNet, episodes: int, seed: int) -> list[float]:
    out = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            with torch.no_grad():
                a = int(net(torch.from_numpy(to_chw(obs))[None]).argmax(1))
            obs, r, term, trunc, _ = env.step(a)
            total += float(r)
            done = term or trunc
        out.append(total)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150_000, help="frames (env steps) to train for")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--env", default="MinAtar/Breakout-v1")
    ap.add_argument("--eval-every", type=int, default=25_000, help="frames between greedy evaluations")
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--out", type=Path, default=None, help="JSON path")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(REPO))
    import gymnasium as gym

    import a2cper_dist.research.minatar_env  # noqa: F401  (registers the MinAtar/ ids)

    torch.set_num_threads(1)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    s = SETTINGS
    env, eval_env = gym.make(args.env), gym.make(args.env)
    obs, _ = env.reset(seed=args.seed)
    chw = to_chw(obs)
    actions = int(env.action_space.n)
    net, target = QNet(chw.shape[0], actions), QNet(chw.shape[0], actions)
    target.load_state_dict(net.state_dict())
    opt = torch.optim.RMSprop(net.parameters(), lr=s["step_size"], alpha=s["squared_grad_momentum"],
                              eps=s["min_squared_grad"], momentum=s["grad_momentum"], centered=True)
    cap = s["replay_size"]
    states = np.zeros((cap, *chw.shape), np.float32)
    nexts = np.zeros((cap, *chw.shape), np.float32)
    acts = np.zeros(cap, np.int64)
    rews = np.zeros(cap, np.float32)
    terms = np.zeros(cap, np.float32)
    rng = np.random.default_rng(args.seed)
    size = updates = 0
    episode_return, episodes = 0.0, []
    evals = []
    t0 = time.perf_counter()
    train_s = 0.0
    for frame in range(args.frames):
        start = s["replay_start_frames"]
        if frame < start:
            eps = 1.0
        else:
            eps = max(s["epsilon_end"], 1.0 + (s["epsilon_end"] - 1.0) * (frame - start) / s["epsilon_frames"])
        if rng.random() < eps:
            a = int(rng.integers(actions))
        else:
            with torch.no_grad():
                a = int(net(torch.from_numpy(chw)[None]).argmax(1))
        obs, r, term, trunc, _ = env.step(a)
        nxt = to_chw(obs)
        i = frame % cap
        states[i], nexts[i], acts[i], rews[i], terms[i] = chw, nxt, a, r, float(term)
        size = min(size + 1, cap)
        episode_return += float(r)
        chw = nxt
        if term or trunc:
            episodes.append((frame + 1, episode_return))
            episode_return = 0.0
            obs, _ = env.reset()
            chw = to_chw(obs)
        if frame >= start and frame % s["train_every_frames"] == 0:
            u0 = time.perf_counter()
            idx = rng.integers(0, size, s["batch_size"])
            x, x2 = torch.from_numpy(states[idx]), torch.from_numpy(nexts[idx])
            q = net(x).gather(1, torch.from_numpy(acts[idx])[:, None]).squeeze(1)
            with torch.no_grad():
                q2 = target(x2).max(1).values * (1.0 - torch.from_numpy(terms[idx]))
                y = torch.from_numpy(rews[idx]) + s["gamma"] * q2
            loss = F.smooth_l1_loss(q, y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            updates += 1
            train_s += time.perf_counter() - u0
        if (frame + 1) % s["target_every_frames"] == 0:
            target.load_state_dict(net.state_dict())
        if (frame + 1) % args.eval_every == 0:
            returns = greedy_return(eval_env, net, args.eval_episodes, 10_000 + 100 * args.seed)
            recent = [g for f, g in episodes if f > frame + 1 - args.eval_every]
            evals.append({"frames": frame + 1, "eval_mean": round(float(np.mean(returns)), 3),
                          "eval_std": round(float(np.std(returns)), 3),
                          "train_return_mean": round(float(np.mean(recent)), 3) if recent else None,
                          "seconds": round(time.perf_counter() - t0, 1)})
            print(json.dumps(evals[-1]), flush=True)
    wall = time.perf_counter() - t0
    result = {"peer": "MinAtar paper's DQN (Young & Tian 2019), settings re-implemented", "env": args.env,
              "seed": args.seed, "frames": args.frames, "settings": s, "actions": actions,
              "torch": torch.__version__, "wall_seconds": round(wall, 1),
              "frames_per_second": round(args.frames / wall, 1),
              "updates": updates, "updates_per_second": round(updates / wall, 1),
              "update_seconds": round(train_s, 1), "evaluations": evals,
              "training_episodes": [{"frames": f, "return": g} for f, g in episodes]}
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
