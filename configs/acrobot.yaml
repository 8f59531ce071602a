# Acrobot-v1: reward threshold -100 (mean greedy return over 20 episodes).
run:
  env_id: Acrobot-v1
  total_env_steps: 50000
