# Acrobot-v1: reward threshold -100 (mean greedy return over 20 episodes).
# Searched for wall time and kept as it is: python -m a2cper_dist.tune --env Acrobot-v1 --trials 10 --seeds 0,1,2
#   --total-env-steps 30000 (results/tuning/acrobot-seconds/): the best of the 10 trials was this config (the
#   defaults), a median of 19.2 s to solve; the next best 21.2 s.
run:
  env_id: Acrobot-v1
  total_env_steps: 50000
