run:
  env_id: CartPole-v1
  algo: a2cper
  seed: 1
  total_env_steps: 50000
  early_stop: false
  in_process: true
env:
  wrappers: []
  image_layout: auto
  image_high: 0.0
network:
  encoder: attention
  d_model: 32
  num_heads: 4
  hidden: 64
  max_tokens: 8
  image_tokens: 36
learner:
  gamma: 0.99
  actor_lr: 0.001
  critic_lr: 0.002
  batch_size: 128
  replay_ratio: 1.0
  tau: 0.04
  target_update_period: 4
  max_grad_norm: 10.0
  entropy_coef: 0.01
  critic_loss: huber
  actor_loss: all_actions
  ratio_clip: 10.0
  publish_every: 10
  batches_per_call: 4
  prefetch: true
  device: auto
  torch_threads: 1
  compile: auto
  malloc_mmap_threshold: 1048576
replay:
  capacity: 100000
  prioritized: true
  alpha: 0.6
  beta0: 0.4
  eps: 0.001
  min_size: 1000
  rate_tolerance: 20.0
worker:
  num_workers: 2
  envs_per_worker: 4
  n_step: 3
  chunk_size: 32
  max_restarts: 3
  min_workers: 1
  unhealthy_after_s: 30.0
  max_pushes_in_flight: 2
  vector_env: sync
  workers_per_process: 1
  startup_concurrency: 0
baselines:
  epsilon_start: 1.0
  epsilon_end: 0.04
  epsilon_decay_steps: 8000
  value_coef: 0.5
  staleness: none
eval:
  episodes: 20
  every_env_steps: 2500
  seed_offset: 10000
  max_episode_steps: 10000
  stop_early: true
checkpoint:
  every_seconds: 0.0
  keep: 3
  max_bytes: 4294967296
resources:
  learner_cpus: 1.0
  replay_cpus: 0.5
  worker_cpus: 0.25
  learner_resources: {}
  replay_resources: {}
versions:
  python: 3.11.7
  platform: Linux-6.18.44-fc-v4990-x86_64-with-glibc2.36
  a2cper_dist: 0.1.0
  ray: 2.61.0
  torch: 2.13.0+cpu
  gymnasium: 1.4.0
  numpy: 2.4.6
  msgpack: 1.2.4
  prometheus-client: 0.27.0
  pyyaml: 6.0.5
reward_threshold: 475.0
address: embedded
