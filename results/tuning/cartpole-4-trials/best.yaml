# Tuning CartPole-v1: median env steps to solve, seeds 0,1, 20,000 env steps per run: trial 3 of 4 finished, median env steps to solve 6324 over seeds 0,1 (2/2 solved); every trial: trials.jsonl
run:
  env_id: CartPole-v1
  total_env_steps: 20000
learner:
  replay_ratio: 2.0
  actor_lr: 0.0006081904467179439
  critic_lr: 0.004237655556818155
  batch_size: 256
  tau: 0.040703831474345045
  target_update_period: 4
worker:
  n_step: 3
replay:
  alpha: 0.6701603981248542
network:
  d_model: 16
  hidden: 64
