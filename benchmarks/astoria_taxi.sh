#!/usr/bin/env bash
# Astoria taxi GoalVIN cells (full 735-node graph; the table's variants sv_vin / se_vin / sl_vin): the exact
# commands behind benchmarks/results/astoria-taxi/PLACEMENT_vin-sSEED (the paper's GNN rows, PLACEMENT-sSEED, are
# astoria_taxi_gnn.sh's). Usage: bash benchmarks/astoria_taxi.sh PLACEMENT:SEED:STEPS...
# e.g. se:0:50000 sv:0:50000 sl:0:50000 (5000 held-out trips each; greedy and Dijkstra rows on the same trips)
set -euo pipefail
# the training flags of every taxi cell (also read by astoria_taxi_1m.sh)
TAXI_ARGS="--set arch=vin vin_backup=gather iterations=80 train_every=16 target_every=10 goals_per_batch=8 sweep=true lr=0.003 cost_loss=100"
if [ "${BASH_SOURCE[0]}" = "$0" ]; then
  METHOD_SUFFIX=_vin TRAIN_ARGS=${TRAIN_ARGS:-$TAXI_ARGS} exec bash "$(dirname "$0")/cells.sh" astoria-taxi "$@"
fi
