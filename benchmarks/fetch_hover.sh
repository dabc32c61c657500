#!/usr/bin/env bash
# Fetch SE/SL cells whose reach leg approaches the cube from above (--env-set hover=0.04: aim 4 cm
# above the cube until within 2 cm of it in xy, then at the cube), same SAC+HER flags as the main
# Fetch cells. Usage: bash benchmarks/fetch_hover.sh se_targets:0:100000 sl_targets:0:100000
# Results: benchmarks/results/hover/fetch-pick-place (baseline-s0 links to the main baseline), read by
#   precondrl table fetch-pick-place --results benchmarks/results/hover
set -euo pipefail
RUNS=runs/hover RESULTS=benchmarks/results/hover \
  TRAIN_ARGS="--set backend=sbx train_freq=16 gradient_steps=16 --env-set hover=0.04" \
  exec bash "$(dirname "$0")/cells.sh" fetch-pick-place "$@"
