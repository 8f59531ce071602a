"""What Taxi-v4's reward threshold (8) asks: the optimal policy's greedy mean, and tabular Q-learning's env steps to it.

    python -m bench.taxi_reference --out bench/results/taxi-reference.json

The optimal policy comes from value iteration on the env's own model (``env.unwrapped.P``,
gamma 0.999); its greedy mean is taken on each run seed's 20 evaluation episodes (the reset seeds
a run evaluates on: ``eval.seed_offset + 100 * seed + i``) and over reset seeds 0-1999. Tabular
Q-learning (alpha 0.1, gamma 0.99, epsilon 0.1, one env) is checked every 2,500 env steps on the
same 20 episodes, up to 400k env steps.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

SEED_OFFSET = 10_000
THRESHOLD = 8.0


def greedy_mean(env: gym.Env, policy: np.ndarray, seeds: list[int]) -> float:
    returns = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(int(policy[obs]))
            total, done = total + float(r), term or trunc
        returns.append(total)
    return float(np.mean(returns))


def eval_seeds(seed: int) -> list[int]:
    return [SEED_OFFSET + 100 * seed + i for i in range(20)]


def optimal_policy(env: gym.Env, gamma: float = 0.999) -> np.ndarray:
    model = env.unwrapped.P
    v = np.zeros(500)
    for _ in range(2000):
        q = np.array([[sum(p * (r + gamma * v[s2] * (not d)) for p, s2, r, d in model[s][a]) for a in range(6)]
                      for s in range(500)])
        if np.abs(q.max(1) - v).max() < 1e-9:
            break
        v = q.max(1)
    return q.argmax(1)


def q_learning_steps(seed: int, limit: int = 400_000) -> int | None:
    env, ev = gym.make("Taxi-v4"), gym.make("Taxi-v4")
    q, rng = np.zeros((500, 6)), np.random.default_rng(seed)
    s, _ = env.reset(seed=seed)
    for step in range(1, limit + 1):
        a = int(rng.integers(6)) if rng.random() < 0.1 else int(q[s].argmax())
        s2, r, term, trunc, _ = env.step(a)
        q[s, a] += 0.1 * (r + 0.99 * (0.0 if term else q[s2].max()) - q[s, a])
        s = env.reset()[0] if term or trunc else s2
        if step % 2500 == 0 and greedy_mean(ev, q.argmax(1), eval_seeds(seed)) >= THRESHOLD:
            return step
    return None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.taxi_reference", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--out", default="bench/results/taxi-reference.json")
    args = p.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    env = gym.make("Taxi-v4")
    policy = optimal_policy(env)
    doc = {"reward_threshold": THRESHOLD,
           "optimal_greedy_mean_on_eval_seeds": {s: greedy_mean(env, policy, eval_seeds(s)) for s in seeds},
           "optimal_greedy_mean_over_reset_seeds_0_1999": greedy_mean(env, policy, list(range(2000))),
           "tabular_q_learning_env_steps_to_threshold": {s: q_learning_steps(s) for s in seeds}}
    print(json.dumps(doc, indent=2))
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
