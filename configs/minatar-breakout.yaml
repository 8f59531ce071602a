# MinAtar Breakout (Young & Tian 2019): a 10x10x4 bool grid (paddle, ball, trail, bricks), 3 actions (the
# minimal set, -v1), +1 per brick, the episode ends when the ball is missed; MinAtar's default sticky actions
# (0.1), as in its paper. No time limit and no reward threshold: a run spends its budget (early_stop does
# nothing). Needs the envs extra (pip install -e ".[envs]"); the module registers the MinAtar/ ids, which
# gymnasium 1.x no longer does from MinAtar's entry point.
#
# The grid is an image: the conv stem's 2x2 patches make 25 cell tokens (network.image_tokens 36).
# Result, seed 0 (docs/results.md, MinAtar section; bench/results/minatar-breakout-seed0.json): greedy eval
# 3.5 at 25k env steps, 5.7 at 150k (random play 0.38), in 1,379 s; this project's DQN with these settings
# (and epsilon over 100k env steps) reached 8.5 at 150k; the MinAtar paper's DQN settings (bench/peers/minatar_dqn.py,
# 24 Dec) 5.7. At 500k env steps (--set run.total_env_steps=500000, 25 Dec; minatar-breakout-500k-seed0-20261225.json)
# 6.6 against that DQN's 17.4, with a quarter of its updates (this ratio's 125k against one a frame).
run:
  env_id: a2cper_dist.research.minatar_env:MinAtar/Breakout-v1
  # What a bounded run fits on a 2-core machine shared with others (about 25 minutes; the MinAtar paper's
  # curves run to 5M frames).
  total_env_steps: 150000
learner:
  # The MinAtar paper's DQN batch. One update call (4 batches of actor and critic through the conv stem) took
  # 128 ms at 32 against 795 ms at 128 (the default), CPU, one thread, the same run.
  batch_size: 32
  # Updates per env step. Each transition is sampled about replay_ratio x batch_size times: 0.25 x 32 = 8,
  # against 0.5 x 128 = 64 by default and 1 x 32 = 32 in the MinAtar paper's DQN. What the budget allows: at
  # about 30 updates/s, 0.25 lets the run take about 120 env steps/s.
  replay_ratio: 0.25
eval:
  # Breakout's greedy episodes run to a few hundred steps once it hits bricks: 10 every 25k env steps keep
  # evaluation a small share of the run.
  episodes: 10
  every_env_steps: 25000
