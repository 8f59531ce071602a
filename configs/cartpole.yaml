# CartPole-v1: reward threshold 475 (mean greedy return over 20 episodes).
run:
  env_id: CartPole-v1
  total_env_steps: 50000
