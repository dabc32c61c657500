#!/usr/bin/env bash
# Fetch cells with the HER baselines' uniform-random exploration (--set random_eps=0.3: 30 % of env
# steps take a uniform action; BN-free, the same for every row), same SAC+HER flags as the main
# Fetch cells otherwise. Usage: bash benchmarks/fetch_random_eps.sh baseline:0:300000 se_targets:0:100000
# Results: benchmarks/results/random-eps/fetch-pick-place, read by
#   precondrl table fetch-pick-place --results benchmarks/results/random-eps
set -euo pipefail
RUNS=runs/random-eps RESULTS=benchmarks/results/random-eps \
  TRAIN_ARGS="--set backend=sbx train_freq=16 gradient_steps=16 random_eps=0.3" \
  exec bash "$(dirname "$0")/cells.sh" fetch-pick-place "$@"
