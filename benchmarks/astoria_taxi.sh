#!/usr/bin/env bash
# Astoria taxi benchmark cells (full 735-node graph, GoalVIN policy): the exact commands behind
# benchmarks/results/astoria-taxi. Usage: bash benchmarks/astoria_taxi.sh PLACEMENT:SEED:STEPS...
# e.g. se:0:100000 sv:0:100000 sl:0:100000 (5000 held-out trips each; greedy and Dijkstra rows on the same trips)
set -euo pipefail
TRAIN_ARGS=${TRAIN_ARGS:---set arch=vin vin_backup=gather iterations=80 train_every=16 target_every=10 goals_per_batch=8 sweep=true lr=0.003 cost_loss=100} \
  exec bash "$(dirname "$0")/cells.sh" astoria-taxi "$@"
