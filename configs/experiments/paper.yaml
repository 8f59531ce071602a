# The paper's comparison (A2CPER against DQN, REINFORCE, AC and ACER) plus A2CPER's ablations.
#   python -m a2cper_dist.experiment --suite configs/experiments/paper.yaml --jobs 2
# Runs are in-process (deterministic per seed) and never stop early; results/paper holds the committed output.
out: results/paper
seeds: 5
eval_every: 2500
eval_episodes: 20
reference: true            # sb3-dqn-zoo, when stable-baselines3 is installed
envs:                      # env id: env-step budget of every run (variants may raise it)
  CartPole-v1: 50000
  Acrobot-v1: 50000
  MountainCar-v0: 60000
variants:                  # name: {algo, set: [--set overrides], budget: {env: steps}, envs: [...], seeds, ablation}
  a2cper: {}
  dqn: {}
  reinforce: {budget: {CartPole-v1: 200000}}   # the issue's usual CartPole budgets: 200k for REINFORCE and AC,
  ac: {budget: {CartPole-v1: 200000}}          # 100k for ACER, 50k for DQN
  acer: {budget: {CartPole-v1: 100000}}
  a2cper-no-attention: {algo: a2cper, set: [network.encoder=mlp], envs: [CartPole-v1], seeds: 3, ablation: true}
  a2cper-uniform-replay: {algo: a2cper, set: [replay.prioritized=false], envs: [CartPole-v1], seeds: 3, ablation: true}
  a2cper-no-target-nets: {algo: a2cper, set: [learner.tau=1, learner.target_update_period=1], envs: [CartPole-v1], seeds: 3, ablation: true}
  a2cper-no-grad-clip: {algo: a2cper, set: [learner.max_grad_norm=0], envs: [CartPole-v1], seeds: 3, ablation: true}
