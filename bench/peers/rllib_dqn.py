"""Peer: RLlib's DQN (new API stack) on the same env, with N env runners: throughput, or time to solve.

    python -m venv .rllib-venv && .rllib-venv/bin/pip install -e . "ray[rllib]==<the installed ray>"  # own venv:
    # ray[rllib] pins gymnasium (1.2.2 at Ray 2.61), older than this project's tests want
    .rllib-venv/bin/python bench/peers/rllib_dqn.py throughput --runners 4 --seconds 20   # env steps/s
    .rllib-venv/bin/python bench/peers/rllib_dqn.py solve --runners 4 --seed 0 --max-env-steps 100000

The settings are RLlib's own tuned CartPole DQN (``rllib/tuned_examples/dqn/cartpole_dqn.py`` at Ray 2.x:
lr 5e-4, train batch 32, prioritized episode replay of 50k (alpha 0.6, beta 0.4), n-step 2 to 5,
double and dueling Q, [256] tanh layers, epsilon 1 -> 0.02 over 10k steps), each env runner stepping
4 env copies as our workers do. ``throughput`` lowers ``training_intensity`` so that the learner does
one update per 200 sampled env steps (as ``bench.scaling``'s ``learner.replay_ratio=0.005``), so the
rate is the sampling path's. ``solve`` keeps the tuned example's updates per env step (``TUNED_INTENSITY``)
whatever the runners and env copies, and evaluates greedily (``explore``
off) for 20 episodes every ``--eval-every`` env steps, the criterion ours uses (mean >= the env's
reward threshold). The env is ``LatencyCartPole-v1`` (CartPole with a 4 ms sleep per step,
``a2cper_dist/research/latency_env.py``) unless ``--env`` says otherwise. One JSON line on stdout.
The Ray it starts is embedded, on 127.0.0.2, and shut down at the end.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from typing import Any

import gymnasium as gym

NODE_IP = "127.0.0.2"
TUNED_INTENSITY = 32 / 5
"""``solve``'s ``training_intensity`` (env steps replayed per env step sampled): the tuned example's own, one update
of 32 per rollout fragment of 5 steps (``n_step``'s upper end) of one runner of one env. Left to RLlib's default
(one update per sampling round of every runner's every env), 4 runners of 4 envs made 16x fewer updates per env
step: the run collapsed to one action and never solved in 200k env steps (docs/scaling.md, 21 Dec, late)."""
ENV = "LatencyCartPole-v1"


def make_env(env_config: dict) -> gym.Env:
    import a2cper_dist.research.latency_env  # noqa: F401  (registers LatencyCartPole-v1)

    return gym.make(env_config["id"])


def build(env_id: str, runners: int, envs_per_runner: int, seed: int, intensity: float | None, eval_episodes: int):
    from ray.rllib.algorithms.dqn import DQNConfig
    from ray.tune.registry import register_env

    register_env("peer-env", make_env)
    config = (
        DQNConfig()
        .environment(env="peer-env", env_config={"id": env_id})
        .env_runners(num_env_runners=runners, num_envs_per_env_runner=envs_per_runner,
                     num_cpus_per_env_runner=0.25)
        .training(lr=0.0005, train_batch_size_per_learner=32, n_step=(2, 5), double_q=True, dueling=True,
                  num_atoms=1, noisy=False,
                  replay_buffer_config={"type": "PrioritizedEpisodeReplayBuffer", "capacity": 50000, "alpha": 0.6,
                                        "beta": 0.4},
                  **({"training_intensity": intensity} if intensity is not None else {}))
        .rl_module(model_config={"fcnet_hiddens": [256], "fcnet_activation": "tanh",
                                 "epsilon": [(0, 1.0), (10000, 0.02)], "fcnet_bias_initializer": "zeros_",
                                 "head_fcnet_hiddens": [256], "head_fcnet_bias_initializer": "zeros_"})
        .debugging(seed=seed, log_level="ERROR")
    )
    if eval_episodes:  # on the driver's local env runner, as ours evaluates in the driver: it needs an env of its own
        config = config.env_runners(create_env_on_local_worker=True).evaluation(
            evaluation_interval=None, evaluation_num_env_runners=0, evaluation_duration=eval_episodes,
            evaluation_duration_unit="episodes", evaluation_config={"explore": False})
    return config.build_algo()


def sampled(result: dict[str, Any]) -> int:
    return int(result.get("num_env_steps_sampled_lifetime", 0) or
               result.get("env_runners", {}).get("num_env_steps_sampled_lifetime", 0))


def throughput(algo: Any, seconds: float, warmup_s: float) -> dict[str, Any]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < warmup_s:
        start_steps = sampled(algo.train())
    start = time.monotonic()
    steps = start_steps
    while time.monotonic() - start < seconds:
        steps = sampled(algo.train())
    wall = time.monotonic() - start
    done = steps - start_steps
    return {"env_steps": done, "seconds": round(wall, 2), "env_steps_per_s": done / wall}


def solve(algo: Any, threshold: float, max_env_steps: int, eval_every: int, t_launch: float) -> dict[str, Any]:
    next_eval, steps, evals = eval_every, 0, []
    while steps < max_env_steps:
        trained = algo.train()
        steps = sampled(trained)
        if steps >= next_eval:
            next_eval += eval_every
            res = algo.evaluate()
            ret = res.get("env_runners", {}).get("episode_return_mean")
            # (env steps, greedy mean, the training episodes' mean with exploration)
            evals.append((steps, ret, trained.get("env_runners", {}).get("episode_return_mean")))
            if ret is not None and ret >= threshold:
                return {"solved": True, "solved_at_env_steps": steps,
                        "solved_at_seconds": round(time.time() - t_launch, 1), "evals": evals}
    return {"solved": False, "env_steps": steps, "seconds": round(time.time() - t_launch, 1), "evals": evals}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=("throughput", "solve"))
    ap.add_argument("--runners", type=int, default=1, help="env runners (remote; each steps --envs copies)")
    ap.add_argument("--envs", type=int, default=4, help="env copies per runner (default 4, as our workers)")
    ap.add_argument("--env", default=ENV, help=f"gymnasium id (default {ENV})")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=20.0, help="throughput: measured seconds after the warm-up")
    ap.add_argument("--warmup", type=float, default=6.0, help="throughput: seconds of training before measuring")
    ap.add_argument("--max-env-steps", type=int, default=100_000, help="solve: budget")
    ap.add_argument("--eval-every", type=int, default=2500, help="solve: env steps between greedy evaluations")
    args = ap.parse_args(argv)
    t_launch = time.time()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    import a2cper_dist.research.latency_env  # noqa: F401

    threshold = gym.spec(args.env).reward_threshold
    ray.init(address="local", _node_ip_address=NODE_IP, num_cpus=max(os.cpu_count() or 1, 1 + args.runners // 4 + 1),
             include_dashboard=False, logging_level=logging.ERROR, log_to_driver=False)
    try:
        if args.mode == "throughput":
            # One update of 32 per 200 sampled steps: intensity = trained / sampled = 32 / 200.
            algo = build(args.env, args.runners, args.envs, args.seed, 32 / 200, 0)
            startup = time.time() - t_launch
            out = throughput(algo, args.seconds, args.warmup)
        else:
            algo = build(args.env, args.runners, args.envs, args.seed, TUNED_INTENSITY, 20)
            startup = time.time() - t_launch
            out = solve(algo, float(threshold), args.max_env_steps, args.eval_every, t_launch)
        algo.stop()
    finally:
        ray.shutdown()
    print(json.dumps({"peer": "rllib-dqn", "mode": args.mode, "env": args.env, "runners": args.runners,
                      "envs_per_runner": args.envs, "seed": args.seed, "startup_s": round(startup, 1),
                      "ray": ray.__version__, **out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
