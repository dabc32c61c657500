#!/usr/bin/env bash
# Fetch cells of the paper's rows under one grounded BN: the grasp zone measured on the real env
# (capture-w15: benchmarks/experiments/2026-12-23-fetch-sv-grounding), on the apparatus of the tables
# (deep-utd2-ln-ebp-rank), a checkpoint every 10k env steps. SE and SL train under the zone (it is recorded in
# each run's config.json, so a resume and every evaluation of the run use it too). A baseline trains under the
# domain's defaults (its BN only observes, so the zone does not change its training) and is evaluated, as
# itself and as SV, with the zone (--env-set on each precondrl eval).
# Usage: bash benchmarks/fetch_capture.sh PLACEMENT:SEED:STEPS...   e.g. se:0:150000 sl:1:150000 baseline:2:300000
# Runs in $RUNS (default runs/capture); result files in $RESULTS/fetch-pick-place/METHOD-sSEED
# (default runs/capture/results: precondrl table fetch-pick-place --results runs/capture/results).
set -euo pipefail
CAPTURE="tau_reach=0.03 tau_below=0.02 tau_above=0.025 window=15"
for cell in "$@"; do
  train_zone="--env-set $CAPTURE" eval_zone=""  # SE / SL: the zone is the run's, so its evaluations have it
  if [[ $cell == baseline:* ]]; then train_zone="" eval_zone="--env-set $CAPTURE"; fi
  RUNS=${RUNS:-runs/capture} RESULTS=${RESULTS:-runs/capture/results} \
    TRAIN_ARGS="--apparatus deep-utd2-ln-ebp-rank --set checkpoint_every=10000${train_zone:+ $train_zone}" \
    RESUME_ARGS="--set checkpoint_every=10000" EVAL_ARGS="$eval_zone" \
    bash "$(dirname "$0")/cells.sh" fetch-pick-place "$cell"
done
