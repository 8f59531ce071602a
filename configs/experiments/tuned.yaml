# The paper's comparison for A2CPER with the searched settings beside its own (issue 22): the same
# budgets, seeds, evaluation and in-process runs as paper.yaml, A2CPER only, and both variants run
# now, on the same code, so the difference is the settings'.
#   python -m a2cper_dist.experiment --suite configs/experiments/tuned.yaml --jobs 2
# a2cper-tuned takes configs/cartpole-tuned.yaml's settings (the CartPole wall-time search,
# results/tuning/cartpole-seconds). Acrobot's search kept the env's own config
# (results/tuning/acrobot-seconds), so it has no tuned variant.
out: results/paper-tuned
seeds: 5
eval_every: 2500
eval_episodes: 20
reference: false
envs:
  CartPole-v1: 50000
variants:
  a2cper: {}
  a2cper-tuned:
    algo: a2cper
    envs: [CartPole-v1]
    set: [learner.actor_lr=0.000856, learner.critic_lr=0.00328, learner.batch_size=256, learner.tau=0.0352,
          worker.n_step=4, replay.alpha=0.352]
