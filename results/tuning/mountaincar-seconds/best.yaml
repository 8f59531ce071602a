# Tuning MountainCar-v0: median seconds to solve, seeds 0,1,2, 50,000 env steps per run: trial 2 of 6 finished, median seconds to solve 114.5 over seeds 0,1,2 (2/3 solved); every trial: trials.jsonl
run:
  env_id: MountainCar-v0
  total_env_steps: 50000
learner:
  actor_lr: 0.0008558894657793092
  critic_lr: 0.003281823923403229
  batch_size: 256
  replay_ratio: 1.0
  tau: 0.03517964032104083
  target_update_period: 4
worker:
  n_step: 4
replay:
  alpha: 0.35227757982092445
network:
  d_model: 32
  hidden: 64
