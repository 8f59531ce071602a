"""``python -m a2cper_dist.reference``: Stable-Baselines3's DQN with rl-baselines3-zoo's tuned settings.

The external reference line of the experiment report (needs ``pip install stable-baselines3``).
The settings are the zoo's (hyperparams/dqn.yml, as in ``shared/peers/sb3_dqn_zoo.py``); the
evaluation is this package's own (``Evaluator``: the same greedy episodes and seeds as every
other run), every ``--eval-every`` env steps, and the run directory has the same files.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from typing import Any

import numpy as np

from a2cper_dist import config as config_mod
from a2cper_dist.persist.rundir import RunDir, atomic_write, versions
from a2cper_dist.runtime import seeding
from a2cper_dist.runtime.envs import check_env, make_env_fn
from a2cper_dist.use.episodes import Evaluator

ZOO: dict[str, dict[str, Any]] = {
    "CartPole-v1": dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000, gamma=0.99,
                        target_update_interval=10, train_freq=256, gradient_steps=128, exploration_fraction=0.16,
                        exploration_final_eps=0.04, policy_kwargs=dict(net_arch=[256, 256])),
    "MountainCar-v0": dict(learning_rate=4e-3, batch_size=128, buffer_size=10_000, learning_starts=1000, gamma=0.98,
                           target_update_interval=600, train_freq=16, gradient_steps=8, exploration_fraction=0.2,
                           exploration_final_eps=0.07, policy_kwargs=dict(net_arch=[256, 256])),
    "Acrobot-v1": dict(learning_rate=6.3e-4, batch_size=128, buffer_size=50_000, learning_starts=0, gamma=0.99,
                       target_update_interval=250, train_freq=4, gradient_steps=-1, exploration_fraction=0.12,
                       exploration_final_eps=0.1, policy_kwargs=dict(net_arch=[256, 256])),
}
ZOO_BUDGETS = {"CartPole-v1": 50_000, "MountainCar-v0": 120_000, "Acrobot-v1": 100_000}
"""The zoo's n_timesteps: its exploration_fraction is a share of these, so the schedule is kept in steps."""


class GreedySB3:
    """What ``Evaluator`` needs of a policy: ``greedy(obs [E, F]) -> actions [E]``."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        actions, _ = self.model.predict(obs, deterministic=True)
        return np.asarray(actions)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m a2cper_dist.reference", description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True, choices=sorted(ZOO))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-env-steps", type=int, default=None, help="default: the zoo's budget for the env")
    p.add_argument("--eval-every", type=int, default=2500)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--run-dir", required=True)
    args = p.parse_args(argv)
    try:
        import torch
        from stable_baselines3 import DQN
        from stable_baselines3.common.callbacks import BaseCallback
    except ImportError:
        print("error: stable-baselines3 is not installed (pip install stable-baselines3)", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    info = check_env(args.env)
    budget = args.total_env_steps or ZOO_BUDGETS[args.env]
    hp = dict(ZOO[args.env])
    hp["exploration_fraction"] = min(1.0, hp["exploration_fraction"] * ZOO_BUDGETS[args.env] / budget)
    run_dir = RunDir(args.run_dir)
    eval_cfg = config_mod.EvalConfig()
    evaluator = Evaluator(info, args.eval_episodes,  # the episodes a run of ours with this seed is scored on
                          seeds=seeding.eval_seeds(args.seed, eval_cfg.seed_offset, args.eval_episodes))
    doc = {"run": {"env_id": args.env, "algo": "sb3-dqn-zoo", "seed": args.seed, "total_env_steps": budget},
           "sb3_dqn": dict(hp), "eval": {"episodes": args.eval_episodes,
                                                               "every_env_steps": args.eval_every},
           "versions": {**versions(), "stable-baselines3": __import__("stable_baselines3").__version__}}
    import yaml

    atomic_write(run_dir.path / "config.yaml", yaml.safe_dump(doc, sort_keys=False))
    t0 = time.time()
    solved_at: list[tuple[int, float]] = []

    class Probe(BaseCallback):
        def _on_step(self) -> bool:
            n = self.num_timesteps
            if n % args.eval_every == 0 or n == budget:
                res = evaluator.run(GreedySB3(self.model))
                run_dir.append_progress({
                    "env_steps": n, "updates": int(self.model._n_updates), "wall_seconds": round(time.time() - t0, 2),
                    "eval_return_mean": res.mean, "eval_return_std": res.std, "train_return_mean": math.nan,
                    "env_steps_per_second": math.nan, "updates_per_second": math.nan, "policy_lag": 0.0,
                    "eval_length_mean": float(np.mean(res.lengths)), "episodes": int(self.model._episode_num)})
                if not solved_at and info.reward_threshold is not None and res.mean >= info.reward_threshold:
                    solved_at.append((n, time.time() - t0))
            return True

    model = DQN("MlpPolicy", make_env_fn(args.env)(), seed=args.seed, device="cpu", verbose=0, **hp)
    model.learn(budget, callback=Probe())
    last = run_dir.rows[-1] if run_dir.rows else {}
    run_dir.write_summary({
        "env_id": args.env, "algo": "sb3-dqn-zoo", "seed": args.seed, "status": "budget spent",
        "solved": bool(solved_at), "solved_at_env_steps": solved_at[0][0] if solved_at else None,
        "solved_at_seconds": round(solved_at[0][1], 2) if solved_at else None, "env_steps": last.get("env_steps", 0),
        "updates": last.get("updates", 0), "wall_seconds": round(time.time() - t0, 2),
        "eval_return_mean": last.get("eval_return_mean"), "eval_return_std": last.get("eval_return_std"),
        "reward_threshold": info.reward_threshold})
    evaluator.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
