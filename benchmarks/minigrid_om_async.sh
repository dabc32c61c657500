#!/usr/bin/env bash
# ObstructedMaze-1Dlh cells trained with async_rollout=true (the next rollout is collected in a worker
# process while the learner updates: two cores busy, one update of policy lag). Same cells and
# evaluation as minigrid_om.sh. Usage: bash benchmarks/minigrid_om_async.sh se:0:500000 baseline:0:10000000
# Results: runs/async/results/minigrid-om-1dlh, read by
#   precondrl table minigrid-om-1dlh --results runs/async/results
set -euo pipefail
RUNS=runs/async RESULTS=${RESULTS:-runs/async/results} TRAIN_ARGS="--set async_rollout=true" \
  exec bash "$(dirname "$0")/minigrid_om.sh" "$@"
