# MountainCar-v0: reward threshold -110 (mean greedy return over 20 episodes).
run:
  env_id: MountainCar-v0
  total_env_steps: 60000
