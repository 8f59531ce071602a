#!/bin/bash
# MountainCar: the search's best (trial 2) against the env's config on seeds 3-5, one after the other per seed.
cd /work/wt/peer
for s in 3 4 5; do
  /work/venv/bin/python -m bench.solve --envs MountainCar-v0 --seeds $s --set run.total_env_steps=50000 \
    --out /work/exp/mc-check-default-seed$s.json
  /work/venv/bin/python -m bench.solve --envs MountainCar-v0 --seeds $s --set run.total_env_steps=50000 \
    --config /work/main/results/tuning/mountaincar-seconds/best.yaml --out /work/exp/mc-check-tuned-seed$s.json
done
echo ALL DONE
