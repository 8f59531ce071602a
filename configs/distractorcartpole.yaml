# DistractorCartPole-v1 (a2cper_dist.research.distractor_env): CartPole-v1 observed through 64 floats, its 4
# state features at positions 0, 16, 32 and 48 and 60 of fresh N(0, 1) noise each step. Issue 19's goal for
# wide vectors: trains at no less than half the updates/s of CartPole's 4 features and solves (475) within
# 20k env steps. python -m a2cper_dist.launch --workers 2 --env a2cper_dist.research.distractor_env:DistractorCartPole-v1
run:
  env_id: a2cper_dist.research.distractor_env:DistractorCartPole-v1
  total_env_steps: 50000
learner:
  replay_ratio: 1.0            # as configs/cartpole.yaml
network:
  # 4 tokens of 16 neighbouring features, each holding one state feature and 15 of noise. With the default 8
  # (tokens of 8: the state in tokens 0, 2, 4, 6, the others noise only) the learner ran at 0.54x CartPole's
  # updates/s (seeds 0-2, one command each: bench/results/solve-distractor-20261221.json); with 4 at 0.67x
  # (solve-distractor-tokens4-cartpole-20261221.json), and the env steps to solve did not get worse: median
  # 27.7k over 3 runs at 8, 29.1k over 6 at 4 (22.8k to 43.4k). docs/results.md has the tables.
  max_tokens: 4
