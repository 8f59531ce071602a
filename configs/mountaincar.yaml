# MountainCar-v0: reward threshold -110 (mean greedy return over 20 episodes).
# Searched for wall time and kept as it is: python -m a2cper_dist.tune --env MountainCar-v0 --trials 10 --seeds 0,1,2
#   --total-env-steps 50000, stopped after 6 trials (results/tuning/mountaincar-seconds/). Its best (the CartPole
#   search's settings with replay ratio 1) solved 2 seeds of 3 there against this config's 1, but on seeds 3-5,
#   run one after the other with bench.solve, this config solved 3 of 3 (median 25.2 s) and that one 2 of 3.
run:
  env_id: MountainCar-v0
  total_env_steps: 60000
