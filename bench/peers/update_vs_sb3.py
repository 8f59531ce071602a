# From shared/peers/update_vs_sb3.py (package paths and lint fixed only): how one update is set against one SB3 step
# (bench.run's rows follow it).
"""How the speed issue's update target is measured: one default A2CPER learner update vs one SB3 DQN gradient
step (zoo CartPole settings), same process, one torch thread, alternating windows so machine noise hits both.
Prints JSON: ms of each and the ratio. Run with the project installed and stable-baselines3 beside it."""
import json
import time

import gymnasium as gym
import numpy as np
import torch

torch.set_num_threads(1)
from stable_baselines3 import DQN  # noqa: E402

from a2cper_dist import config as C  # noqa: E402
from a2cper_dist.runtime.learner import Learner  # noqa: E402
from a2cper_dist.runtime.types import SampledBatch, TransitionBatch  # noqa: E402

rng = np.random.default_rng(0)
K, B, F, A = 4, 128, 4, 2
data = TransitionBatch(rng.standard_normal((K, B, F), dtype=np.float32), rng.integers(0, A, (K, B)),
                       rng.standard_normal((K, B), dtype=np.float32), rng.standard_normal((K, B, F), dtype=np.float32),
                       np.full((K, B), 0.97, np.float32), np.zeros((K, B), np.float32),
                       np.full((K, B, A), 0.5, np.float32))
sb = SampledBatch(data, np.zeros((K, B), np.int64), np.zeros((K, B), np.int64), np.ones((K, B), np.float32))
learner = Learner(C.load(None, []), F, A)
dqn = DQN("MlpPolicy", gym.make("CartPole-v1"), learning_rate=2.3e-3, batch_size=64, buffer_size=100_000,
          learning_starts=1000, gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
          exploration_fraction=0.16, exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256]), seed=0,
          verbose=0)
dqn.learn(2000)

def ours():
    learner.update(sb)
    return K
def theirs():
    dqn.train(gradient_steps=32, batch_size=64)
    return 32

for f in (ours, theirs):  # warm-up (and any compile)
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < 3.0:
        f()
a, b = [], []
for _ in range(5):
    for f, acc in ((ours, a), (theirs, b)):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < 1.5:
            n += f()
        acc.append((time.perf_counter() - t0) / n * 1e3)
ma, mb = float(np.median(a)), float(np.median(b))
print(json.dumps({"a2cper_ms": ma, "sb3_dqn_ms": mb, "ratio": ma / mb}))
