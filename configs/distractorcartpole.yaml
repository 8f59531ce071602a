# DistractorCartPole-v1 (a2cper_dist.research.distractor_env): CartPole-v1 observed through 64 floats, its 4
# state features at positions 0, 16, 32 and 48 and 60 of fresh N(0, 1) noise each step. Issue 19's goal for
# wide vectors: trains at no less than half the updates/s of CartPole's 4 features and solves (475) within
# 20k env steps. python -m a2cper_dist.launch --workers 2 --env a2cper_dist.research.distractor_env:DistractorCartPole-v1
# The attention groups the 64 features into network.max_tokens = 8 tokens of 8: the state lies in tokens 0,
# 2, 4 and 6, one feature each, and tokens 1, 3, 5 and 7 are noise only.
run:
  env_id: a2cper_dist.research.distractor_env:DistractorCartPole-v1
  total_env_steps: 50000
learner:
  replay_ratio: 1.0            # as configs/cartpole.yaml
