#!/usr/bin/env bash
# Fetch cells whose evaluations use a Polyak average of the actor (--set policy_ema=0.995 per
# gradient step); training is the main Fetch cells' exactly (same flags, same seeds, same
# trajectories: the average is only evaluated, and the live actor's success is logged beside it
# as success_eval_raw). Usage: bash benchmarks/fetch_ema.sh se_targets:0:100000 sl_targets:0:100000
# Results: benchmarks/results/ema/fetch-pick-place, read by
#   precondrl table fetch-pick-place --results benchmarks/results/ema
set -euo pipefail
RUNS=runs/ema RESULTS=benchmarks/results/ema \
  TRAIN_ARGS="--set backend=sbx train_freq=16 gradient_steps=16 policy_ema=0.995" \
  exec bash "$(dirname "$0")/cells.sh" fetch-pick-place "$@"
