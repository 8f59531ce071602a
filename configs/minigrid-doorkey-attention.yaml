# MiniGrid-DoorKey-5x5 with the attention encoder (pip install -e ".[envs]"): configs/minigrid-doorkey.yaml's
# settings, but MiniGrid's direction beside its image, and the attention weighing the image's conv-stem cells
# (2x2 patches, 16 tokens) against the direction's embedded token, so `evaluate --attention` shows which cells and
# whether the direction drive the policy. The replay keeps the Dict's rows as uint8 (332 bytes a transition).
#   python -m a2cper_dist.launch --config configs/minigrid-doorkey-attention.yaml --workers 2
# Measured (21 Dec, --workers 2, one run per seed; docs/results.md, MiniGrid section;
# bench/results/minigrid-attention-dict-20261221.json): solved seeds 0 / 2 at 90,692 / 40,383 env steps
# (407 s, compiling failed and it trained eager, / 171 s); seed 1 never reached the goal in 100k (train 0.03).
# The image alone with the attention encoder solved neither seed 0 nor 1 (greedy 0.53 and 0.19 at 100k, train
# about 0.5). The mlp config solves in fewer env steps (15k to 51k, 4 of 5 runs): it stays the env's config.
run:
  env_id: bench.peers.doorkey:MiniGrid-DoorKey-5x5-Solve-v0
  total_env_steps: 100000
env:
  # The Text mission cannot be encoded; the image and the direction can (a Dict of two parts).
  wrappers:
    - {name: FilterObservation, kwargs: {filter_keys: [image, direction]}}
  image_high: 10
network:
  encoder: attention
learner:
  replay_ratio: 0.25
  batch_size: 64
worker:
  n_step: 5
eval:
  every_env_steps: 5000
