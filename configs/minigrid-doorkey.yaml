# MiniGrid-DoorKey-5x5 (pip install -e ".[envs]"): pick up the key, open the door, reach the goal; the reward is
# sparse (1 - 0.9 * steps / 250 on reaching the goal, 0 otherwise; MiniGrid's own max_steps of 250 truncates).
# Solved: a greedy mean of 0.9 over 20 episodes (bench/peers/doorkey.py registers the env with that threshold,
# MiniGrid gives none), the criterion SB3's PPO peer is held to too:
#   python -m bench.race --env MiniGrid-DoorKey-5x5-v0     (docs/results.md, MiniGrid section)
#   python -m a2cper_dist.launch --config configs/minigrid-doorkey.yaml --workers 2
run:
  env_id: bench.peers.doorkey:MiniGrid-DoorKey-5x5-Solve-v0
  # The zoo's budget for PPO on this env (hyperparams/ppo.yml, n_timesteps 1e5).
  total_env_steps: 100000
env:
  # MiniGrid's observation is Dict(image 7x7x3 uint8 of object/colour/state indices, direction, mission text);
  # the Text part cannot be encoded. The image alone is egocentric (the agent sits at its bottom middle, facing
  # up), so the direction adds nothing the policy needs; a Dict of one key is that image, which keeps the conv
  # stem (an image beside the direction would be flat features).
  wrappers:
    - {name: FilterObservation, kwargs: {filter_keys: [image]}}
  # The grid holds indices (object up to 10, colour up to 5, state up to 2) in a Box declared [0, 255]: read as
  # value / 10, not / 255. The mlp below solved seeds 0 / 1 at 15.4k / 20.5k env steps so (bench.race, 21 Dec,
  # race-minigrid-mlp-high10-*.json) against 50.5k / 55.9k at 1/255; seed 2 solved neither way in 100k (0.34
  # and 0.82 at the end). With it the attention encoder learns too (train return 0.5 by 35k; a greedy 0.53 at
  # 100k, unsolved), where at 1/255 it stayed at the random policy's level.
  image_high: 10
network:
  # The mlp encoder (the no-attention ablation: the image's 147 values flattened and scaled), because it is the
  # one that solved (seed 0, bench.race, docs/results.md): 50.5k env steps to a greedy 0.92, train return
  # 0.04 -> 0.70 by 35k. The attention encoder with its conv stem (2x2 patches, 16 tokens) at the same settings
  # stayed at a greedy 0.0 through all 100k env steps, its train return at the random policy's 0.02-0.05; one
  # update call (4 batches of 128) of it cost 340 ms at 16 tokens and 340 ms at 4 on the loaded machine.
  encoder: mlp
learner:
  # The first run at the defaults (replay_ratio 0.5, batch 128, --workers 2, load average 13) trained at 8-9
  # updates/s and so 16-34 env steps/s: the rate limiter held the workers to the learner. A sparse reward needs
  # env steps more than updates: a quarter of an update per env step, on batches of 64 (not measured apart from
  # each other or from the n-step change; the solved run above trained at 58 updates/s, 237 env steps/s).
  replay_ratio: 0.25
  batch_size: 64
worker:
  # The goal's reward reaches the key-and-door steps before it sooner with 5-step returns (as Taxi's config).
  n_step: 5
eval:
  # A greedy policy that fails plays all 250 steps of each of the 20 episodes: 5,000 env steps per evaluation,
  # as many as the training steps between two of them at the default 2,500. Every 5,000 halves that share;
  # SB3's peer evaluates on the same schedule (bench.race passes it).
  every_env_steps: 5000
