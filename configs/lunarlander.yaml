# LunarLander-v3: reward threshold 200 (mean greedy return over 20 episodes). 8 float features, 4 actions.
# Issue 19's goal: solved within 200k env steps (python -m bench.race --env LunarLander-v3 races it against
# SB3's DQN with the zoo's settings). Needs gymnasium's Box2D env: pip install -e ".[envs]".
run:
  env_id: LunarLander-v3
  total_env_steps: 200000
learner:
  # LunarLander's returns run to hundreds (a crash is -100, a landing +100 to +140), so the advantages in the
  # actor loss are far larger than CartPole's and the default entropy bonus (0.01) weighs nothing beside them:
  # with the defaults (seed 0 on Ray) the greedy policy had collapsed by 5k env steps (eval -561, the same
  # return at 5k and 7.5k, train return falling from -241 to -391). In-process at seed 0, with the learning
  # rates below, entropy 0.05 reached eval -74 and 0.2 reached -36 by 5k env steps.
  entropy_coef: 0.2
  # Halved from the defaults (1e-3 and 2e-3) together with the entropy change; not measured apart from it.
  actor_lr: 0.0005
  critic_lr: 0.001
