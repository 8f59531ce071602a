# Every config field with its default. Precedence: these defaults < configs/<env>.yaml (or --config)
# < launch flags (--env, --workers, --seed, ...) < --set section.field=value.
# Written by `python -m a2cper_dist.config > configs/default.yaml`.

run:
  env_id: CartPole-v1  # Gymnasium id, or module:EnvId to import module first (it registers the env).
  algo: a2cper  # a2cper, or a baseline: dqn (double DQN, PER), reinforce, ac (n-step A2C), acer; each starts from its own defaults.
  seed: 0  # Base seed: networks, env workers (seed + worker index), evaluation.
  total_env_steps: 100000  # Budget of environment steps over all workers.
  early_stop: true  # Stop as soon as a greedy evaluation reaches the env's reward threshold.
  in_process: false  # Run the same wiring without Ray, in one process (debugging).

env:
  wrappers: []  # Gymnasium observation wrappers applied in order in front of every copy of the env (workers, evaluation, video, a trained policy): a list of {name: ResizeObservation, kwargs: {shape: [12, 12]}}; names from GrayscaleObservation, ResizeObservation (needs the images extra), FrameStackObservation, FilterObservation, FlattenObservation.
  image_layout: auto  # How an image observation (a rank-3 integer Box in [0, 255]) is laid out: hwc, chw, or auto (channels first only when the first axis is shorter than the last; a tie such as (10, 10, 10) is channels last).
  image_high: 0.0  # The most an image observation's values reach, which the networks divide them by; 0: the Box's own high (255 for frames). A grid of indices declared as a [0, 255] Box (MiniGrid's object, colour and state indices reach 10) otherwise reaches the networks as values of at most 0.04.

network:
  encoder: attention  # attention (feature tokens + self-attention) or mlp (the no-attention ablation).
  d_model: 32  # Token width of the attention encoder.
  num_heads: 4  # Attention heads; must divide d_model.
  hidden: 64  # Width of the MLP head after pooling (and of the mlp encoder).
  max_tokens: 8  # Most tokens of the attention encoder (>= 2): an observation of more features gets one token per group of ceil(F / max_tokens) neighbouring features (a linear projection of each group), so the update's cost stays bounded in F. At 8 a 64-feature update costs about twice a 4-feature one; at 16 about four times (measured: docs/algorithms.md).
  image_tokens: 36  # Most tokens of an image observation, or of a Dict's image part (>= 2): the cells of the convolutional stem's feature map, whose patch is the smallest that keeps at most this many (10x10: 2x2 patches, 25 tokens; 24x24: 4x4, 36).

learner:
  gamma: 0.99  # Discount factor, in [0, 1].
  actor_lr: 0.001  # Adam learning rate of the actor (> 0).
  critic_lr: 0.002  # Adam learning rate of the critic (> 0).
  batch_size: 128  # Transitions per update.
  replay_ratio: 0.5  # Updates per env step that the rate limiter holds the learner to (> 0).
  tau: 0.04  # Polyak rate of the target networks, in (0, 1]; 1 with target_update_period K is a hard update.
  target_update_period: 4  # Updates between target-network updates (a multiple of batches_per_call computes targets once per call).
  max_grad_norm: 10.0  # Global-norm gradient clip per network; 0 disables clipping.
  entropy_coef: 0.01  # Entropy bonus of the actor loss (>= 0).
  critic_loss: huber  # huber or mse.
  actor_loss: all_actions  # all_actions (sum over actions of pi * advantage) or sampled (paper eq. 6-7, truncated ratio).
  ratio_clip: 10.0  # Truncation c of the importance ratio in the sampled actor loss.
  publish_every: 10  # Updates between actor-weight publications to the env workers.
  batches_per_call: 4  # Batches fetched from the replay per request (fewer round trips).
  prefetch: true  # Request the next batches before training on the current ones (their priorities then lag one request).
  device: auto  # auto (CUDA when present), cpu or cuda.
  torch_threads: 1  # Torch intra-op threads of the learner.
  compile: auto  # torch.compile of the update (same maths, a few fused kernels; see a2cper_dist/nn/compiled.py): eager, blocking (compile before the first update: tens of seconds on a machine whose inductor cache is empty, about two after), background (eager updates until the compiled ones are ready), auto (background under Ray, eager in-process, which keeps in-process runs deterministic).
  malloc_mmap_threshold: 1048576  # Bytes: in the learner's process, blocks this large get their own mmap, so long runs cannot fragment its heap (glibc only; see a2cper_dist/telemetry/heap.py). 0 keeps glibc's dynamic threshold: 10 to 25% more updates/s with batches of 1024 (measured), but the learner's memory grows through the run.

replay:
  capacity: 100000  # Transitions held; the oldest are overwritten.
  prioritized: true  # Prioritized sampling; false is the uniform-replay ablation.
  alpha: 0.6  # Priority exponent (>= 0): p = (|delta| + eps) ** alpha.
  beta0: 0.4  # Initial importance-weight exponent, in [0, 1], annealed to 1 over total_env_steps.
  eps: 0.001  # Added to |delta| so no transition has zero priority (> 0).
  min_size: 1000  # Transitions stored before the first sample.
  rate_tolerance: 20.0  # Updates the learner may run ahead of or behind replay_ratio * inserts before one side waits.
  shards: 1  # Replay actors (>= 1; off-policy algorithms only). Each holds capacity / shards transitions and takes the pushes of the workers whose index modulo shards is its own; the learner asks them in proportion to their priority masses (a2cper_dist.replay.shards). For a cluster whose workers push more than one replay actor can take (docs/scaling.md); on one machine one is enough. It must divide worker.num_workers, so that every shard gets the same share of the data.

worker:
  num_workers: 2  # Env-worker actors (>= 1).
  envs_per_worker: 4  # Env copies each worker steps together with one batched inference.
  n_step: 3  # Steps summed into one transition's return (>= 1).
  chunk_size: 32  # Transitions per push to the replay.
  max_restarts: 3  # Times Ray restarts a dead env worker (with the newest weights) before it is retired.
  min_workers: 1  # The run stops with an error when fewer env workers than this are alive.
  unhealthy_after_s: 30.0  # A worker that has not answered the driver for this long is reported unhealthy (and not waited for).
  max_pushes_in_flight: 2  # Pushes a worker may have unacknowledged before it waits.
  vector_env: sync  # How a worker steps its envs_per_worker copies: sync (one after another, in the worker's process) or async (each in a subprocess, all at once: for an env whose step waits, a simulator or a server; see docs/scaling.md).
  workers_per_process: 1  # Env workers that share one Ray actor process, each stepping in its own thread (>= 1). Each Ray worker process costs CPU of its own whatever it runs (its core worker's threads, the wake-ups of its main thread): past a few workers per core, sharing a process (4, say) lets the env work fill the cores instead (docs/scaling.md). A shell of several asks for their resources.worker_cpus summed; a kill, crash or hang of the process restarts all of them (each counts it; these restarts count per process); a worker whose loop fails (its env raised) restarts alone in its thread, with max_restarts of its own; a retired one stops while the others go on.
  startup_concurrency: 0  # Ray worker processes the embedded cluster starts at once; 0 keeps Ray's default (the core count). Each process imports the package (the learner's also torch, about 2 s of CPU), so on a machine without idle cores a higher value starts them no faster (docs/scaling.md); a joined cluster (--address) keeps its own setting.

baselines:
  epsilon_start: 1.0  # dqn: exploration rate at the first env step, in [0, 1].
  epsilon_end: 0.04  # dqn: exploration rate after epsilon_decay_steps, in [0, 1].
  epsilon_decay_steps: 8000  # dqn: env steps (over all workers) of the linear decay from epsilon_start to epsilon_end.
  value_coef: 0.5  # reinforce, ac: weight of the value (baseline) loss (> 0).
  staleness: none  # reinforce, ac, on Ray, where an episode spans many weight versions: none (the data counts as on-policy), ratio (each term weighted by min(learner.ratio_clip, pi/mu) from the behaviour probabilities each transition stores) or episode (each env of a worker adopts new weights at its own episode end).

eval:
  episodes: 20  # Greedy episodes per evaluation.
  every_env_steps: 2500  # Env steps between evaluations.
  seed_offset: 10000  # Part of the evaluation stream's key: the episodes' seeds are seeding.eval_seeds(run.seed, seed_offset, episodes).
  max_episode_steps: 10000  # Cap on an evaluation episode's steps when the env has no time limit of its own (its max_episode_steps wins); episodes cut there are reported.
  stop_early: true  # Stop an evaluation before the budget's end as soon as its mean can no longer reach the env's reward threshold (envs with a known step-reward bound: use.episodes.MAX_STEP_REWARD); its row then has eval_stopped 1 and lower-bound eval_* values. "Solved" is always a whole evaluation's mean.

checkpoint:
  every_seconds: 300.0  # Seconds between checkpoints (one is also written at the end and on Ctrl-C / SIGTERM); 0 disables them.
  keep: 3  # Complete checkpoints kept in RUN_DIR/checkpoints; older ones are deleted.
  max_bytes: 4294967296  # Largest checkpoint part read back (a file claiming more is refused before it is parsed).

resources:
  learner_cpus: 1.0  # Logical CPUs requested by the learner actor.
  replay_cpus: 0.5  # Logical CPUs requested by the replay actor.
  worker_cpus: 0.25  # Logical CPUs requested by each env worker.
  learner_resources: {}  # Custom Ray resources the learner needs (e.g. {"GPU": 1}) to pin it to a node.
  replay_resources: {}  # Custom Ray resources the replay actor needs, to pin it to a node (e.g. the learner's).
