# Tuning Acrobot-v1: median seconds to solve, seeds 0,1,2, 30,000 env steps per run: trial 1 of 10 finished, median seconds to solve 19.21 over seeds 0,1,2 (3/3 solved); every trial: trials.jsonl
run:
  env_id: Acrobot-v1
  total_env_steps: 30000
learner:
  actor_lr: 0.001
  critic_lr: 0.002
  batch_size: 128
  replay_ratio: 0.5
  tau: 0.04
  target_update_period: 4
worker:
  n_step: 3
replay:
  alpha: 0.6
network:
  d_model: 32
  hidden: 64
