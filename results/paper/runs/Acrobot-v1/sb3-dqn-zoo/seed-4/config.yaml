run:
  env_id: Acrobot-v1
  algo: sb3-dqn-zoo
  seed: 4
  total_env_steps: 50000
sb3_dqn:
  learning_rate: 0.00063
  batch_size: 128
  buffer_size: 50000
  learning_starts: 0
  gamma: 0.99
  target_update_interval: 250
  train_freq: 4
  gradient_steps: -1
  exploration_fraction: 0.24
  exploration_final_eps: 0.1
  policy_kwargs:
    net_arch:
    - 256
    - 256
eval:
  episodes: 20
  every_env_steps: 2500
versions:
  python: 3.11.7
  platform: Linux-6.18.44-fc-v1782-x86_64-with-glibc2.36
  a2cper_dist: 0.1.0
  ray: 2.61.0
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  numpy: 2.4.6
  msgpack: 1.2.4
  prometheus-client: 0.26.0
  pyyaml: 6.0.4
  stable-baselines3: 2.9.2
