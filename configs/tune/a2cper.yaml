# The search space of `python -m a2cper_dist.tune` for A2CPER (the default --space).
# Each key is a config field (section.field); each value one distribution:
#   {uniform: [low, high]}, {loguniform: [low, high]}, {int: [low, high]} (both ends included),
#   {logint: [low, high]}, or {choice: [v1, v2, ...]}.
# The env's own config (configs/<env>.yaml or --config, then --set) gives every field not named here,
# and it is the first trial whenever each of its values lies in this space.
# Ranges are around the hand-set defaults (config.py, configs/cartpole.yaml): the learning rates and tau a
# decade or so either side, the rest over the values that change the cost of an update or its data.
space:
  learner.actor_lr: {loguniform: [1.0e-4, 5.0e-3]}
  learner.critic_lr: {loguniform: [2.0e-4, 1.0e-2]}
  learner.batch_size: {choice: [32, 64, 128, 256]}
  learner.replay_ratio: {choice: [0.25, 0.5, 1.0, 2.0]}
  worker.n_step: {int: [1, 5]}
  learner.tau: {loguniform: [0.005, 0.2]}
  learner.target_update_period: {choice: [1, 4, 8]}
  replay.alpha: {uniform: [0.3, 0.9]}
  network.d_model: {choice: [16, 32, 64]}
  network.hidden: {choice: [32, 64, 128]}
