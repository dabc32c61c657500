#!/usr/bin/env bash
# Fetch cells with both uniform-random exploration (random_eps=0.3, as in fetch_random_eps.sh) and
# the Polyak-averaged actor for evaluation (policy_ema=0.995, as in fetch_ema.sh). Training is that of
# fetch_random_eps.sh exactly (same seeds, same trajectories); only the evaluated weights differ.
# Usage: bash benchmarks/fetch_ema_random_eps.sh baseline:0:300000
# Results: benchmarks/results/ema-random-eps/fetch-pick-place
set -euo pipefail
RUNS=runs/ema-random-eps RESULTS=benchmarks/results/ema-random-eps \
  TRAIN_ARGS="--set backend=sbx train_freq=16 gradient_steps=16 random_eps=0.3 policy_ema=0.995" \
  exec bash "$(dirname "$0")/cells.sh" fetch-pick-place "$@"
