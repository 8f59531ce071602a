# Taxi-v4: reward threshold 8 (mean greedy return over 20 episodes; gymnasium's spec). 500 states, a Discrete
# observation: one embedded token (A2CPER's attention) or one-hot rows (the mlp), not 500 feature tokens.
#
# NOT SOLVED: the threshold is above the optimal policy's mean (7.98 over 2,000 episodes; 7.6 on seed 2's
# 20 evaluation episodes: python -m bench.taxi_reference), and these settings are the best measured, not a solve
# (docs/results.md, bench/results/solve-taxi.json).
#
# The project's DQN (double DQN, PER), not A2CPER: A2CPER's softmax actor learns to avoid pickup and dropoff
# everywhere (-10 where illegal) and then never finds a delivery. Measured with --workers 2, seed 0: with
# learner.entropy_coef 0.01 (the default), 0.05, 0.3 and 1.0 its greedy evaluation stayed at -200 (no delivery)
# through 38k, 70k, 25k and 44k env steps. DQN's epsilon-greedy keeps trying every action.
run:
  env_id: Taxi-v4
  algo: dqn
  total_env_steps: 150000
baselines:
  # A longer decay than DQN's 8k: at 8k, with a target update every 8 updates and 3-step returns, seed 0's greedy
  # evaluation was still -139 after 90k env steps (train -161); with these settings, -118 after the
  # 150k budget (train -106; seeds 1 and 2 at -200 and -248 when stopped at 71k and 69k).
  epsilon_decay_steps: 20000
learner:
  target_update_period: 100
worker:
  # The +20 of a delivery reaches the pickup sooner with 5-step returns.
  n_step: 5
