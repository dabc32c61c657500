#!/usr/bin/env bash
# Fetch cells under one named apparatus (precondrl.experiments.apparatus: precondrl train --apparatus VARIANT);
# each variant has its own run directories, runs/VARIANT/fetch-pick-place/METHOD-sSEED.
# Usage: bash benchmarks/fetch_variant.sh VARIANT PLACEMENT:SEED:STEPS...
#   e.g. bash benchmarks/fetch_variant.sh deep-utd2-ln-ebp-rank se_targets:0:60000
# Results: deep-utd2-ln-ebp-rank is the apparatus of the tables: its result files go to
#   benchmarks/results/fetch-pick-place/METHOD-sSEED, read by precondrl table fetch-pick-place. Every other variant
#   writes to runs/VARIANT/results/fetch-pick-place (precondrl table fetch-pick-place --results runs/VARIANT/results);
#   $RESULTS overrides either. The variants, their --set keys and --env-set options:
#   precondrl config fetch-pick-place [--apparatus VARIANT] (every one is sbx 16/16 with one change or more;
#   docs/experiments.md has why each was tried). An unknown VARIANT stops the first cell before it writes anything,
#   with the known names.
# $EXTRA_SET adds --set keys that do not change training, e.g. EXTRA_SET=checkpoint_every=10000
# (a checkpoint every 10k steps instead of 20k, for a cell that must be snapshotted before its machine goes away);
# on a resume too, where it is saved into the run's config.json.
set -euo pipefail
variant=${1:?usage: fetch_variant.sh VARIANT PLACEMENT:SEED:STEPS...}; shift
results=runs/$variant/results
if [ "$variant" = deep-utd2-ln-ebp-rank ]; then results=benchmarks/results; fi
RUNS=runs/$variant RESULTS=${RESULTS:-$results} \
  TRAIN_ARGS="--apparatus $variant${EXTRA_SET:+ --set $EXTRA_SET}" \
  RESUME_ARGS="${EXTRA_SET:+--set $EXTRA_SET}" \
  exec bash "$(dirname "$0")/cells.sh" fetch-pick-place "$@"
