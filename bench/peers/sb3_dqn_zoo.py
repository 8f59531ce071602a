# From shared/peers/sb3_dqn_zoo.py (the protocol the peer was measured with; bench.race runs it), with lint fixes,
# the zoo's LunarLander settings, an optional budget, and the evaluation episodes of a2cper_dist's own evaluator.
# Reference measurement of a peer (not part of the project): pip install stable-baselines3, then
# python sb3_dqn_zoo.py CartPole-v1 0            (the zoo's budget)
# python sb3_dqn_zoo.py LunarLander-v3 0 200000  (a budget of 200k env steps)
"""Peer anchor: Stable-Baselines3 DQN with rl-baselines3-zoo's tuned settings
(hyperparams/dqn.yml at the zoo's 2026-04 head) for CartPole-v1, Acrobot-v1, MountainCar-v0
and LunarLander-v3 (the zoo's LunarLander-v2 entry; v3 only fixed bugs of the env).
Prints one JSON line: env steps and training seconds until a greedy evaluation over 20
episodes first reaches the env's reward threshold, checked every 2,500 steps.

A budget other than the zoo's keeps the zoo's exploration schedule in env steps (epsilon reaches
its final value after exploration_fraction x the zoo's n_timesteps), so a longer run explores no
longer than the zoo's. The evaluation episodes are a2cper_dist's for the same run seed
(``a2cper_dist.runtime.seeding.eval_seeds`` with the default eval.seed_offset of 10,000, written
out here so the peer imports nothing of the project): both sides are scored on the same episodes."""
import json
import signal
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

# A run stopped from outside (SIGTERM, as bench.race does past its time limit) ends its training at the next
# step and still prints its line, unsolved.
stop_requested = []
signal.signal(signal.SIGTERM, lambda signum, frame: stop_requested.append(signum))

ZOO = {
    "CartPole-v1": dict(n=50_000, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
                        gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
                        exploration_fraction=0.16, exploration_final_eps=0.04),
    # No zoo entry: the wide benchmark env (CartPole's 4 features among 60 of noise) takes CartPole's, whose
    # dynamics it has. gym.make imports the module named before the colon.
    "a2cper_dist.research.distractor_env:DistractorCartPole-v1": dict(
        n=50_000, learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000, gamma=0.99,
        target_update_interval=10, train_freq=256, gradient_steps=128, exploration_fraction=0.16,
        exploration_final_eps=0.04),
    "MountainCar-v0": dict(n=120_000, learning_rate=4e-3, batch_size=128, buffer_size=10_000, learning_starts=1000,
                           gamma=0.98, target_update_interval=600, train_freq=16, gradient_steps=8,
                           exploration_fraction=0.2, exploration_final_eps=0.07),
    "Acrobot-v1": dict(n=100_000, learning_rate=6.3e-4, batch_size=128, buffer_size=50_000, learning_starts=0,
                       gamma=0.99, target_update_interval=250, train_freq=4, gradient_steps=-1,
                       exploration_fraction=0.12, exploration_final_eps=0.1),
    "LunarLander-v3": dict(n=100_000, learning_rate=6.3e-4, batch_size=128, buffer_size=50_000, learning_starts=0,
                           gamma=0.99, target_update_interval=250, train_freq=4, gradient_steps=-1,
                           exploration_fraction=0.12, exploration_final_eps=0.1),
}
EVAL_STREAM, EVAL_SEED_OFFSET, EVAL_EPISODES = 2, 10_000, 20
env_id = sys.argv[1] if len(sys.argv) > 1 else "CartPole-v1"
seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
hp = dict(ZOO[env_id])
zoo_budget = hp.pop("n")
budget = int(sys.argv[3]) if len(sys.argv) > 3 else zoo_budget
hp["exploration_fraction"] *= zoo_budget / budget
torch.set_num_threads(1)
threshold = gym.make(env_id).spec.reward_threshold  # (gym.spec does not take a module:EnvId)


eval_seeds = np.random.SeedSequence(seed, spawn_key=(EVAL_STREAM, EVAL_SEED_OFFSET)).generate_state(EVAL_EPISODES)


def evaluate(model):
    """Mean greedy return over the evaluation episodes; None when a stop was requested meanwhile."""
    env = gym.make(env_id)
    rets = []
    for s in eval_seeds:
        o, _ = env.reset(seed=int(s))
        done, R = False, 0.0
        while not done:
            if stop_requested:
                return None
            a, _ = model.predict(o, deterministic=True)
            o, r, term, trunc, _ = env.step(int(a))
            R += r
            done = term or trunc
        rets.append(R)
    return float(np.mean(rets))


class Probe(BaseCallback):
    def __init__(self):
        super().__init__()
        self.t0 = time.time()
        self.eval_s = 0.0
        self.hit = None
        self.last = None
        self.evals = []  # [env steps, mean greedy return] of every evaluation

    def _on_step(self):
        if stop_requested:
            return False
        if self.num_timesteps % 2500 == 0:
            t = time.time()
            mean = evaluate(self.model)
            self.eval_s += time.time() - t
            if mean is None:
                return False
            self.last = mean
            self.evals.append([self.num_timesteps, round(mean, 2)])
            if self.last >= threshold and self.hit is None:
                self.hit = (self.num_timesteps, time.time() - self.t0 - self.eval_s, time.time() - self.t0)
                return False
        return True


model = DQN("MlpPolicy", gym.make(env_id), policy_kwargs=dict(net_arch=[256, 256]), seed=seed, device="cpu",
            verbose=0, **hp)
p = Probe()
t0 = time.time()
model.learn(budget, callback=p)
print(json.dumps({"peer": "sb3-dqn-zoo", "env": env_id, "seed": seed, "budget": budget, "solved": p.hit is not None,
                  "solved_at_env_steps": p.hit[0] if p.hit else None,
                  "train_seconds_to_solve": round(p.hit[1], 1) if p.hit else None,
                  "seconds_to_solve_with_evals": round(p.hit[2], 1) if p.hit else None,
                  "env_steps": model.num_timesteps, "stopped": bool(stop_requested), "last_eval": p.last,
                  "evals": p.evals,
                  "wall_seconds": round(time.time() - t0, 1)}))
