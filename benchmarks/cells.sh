#!/usr/bin/env bash
# Train + evaluate benchmark cells; the exact commands behind benchmarks/results/ENV.
# Resumable: a finished cell is skipped, an interrupted one resumes from its checkpoint.
# Usage: bash benchmarks/cells.sh ENV PLACEMENT:SEED:STEPS...   e.g. bash benchmarks/cells.sh fetch-pick-place se:0:100000
# Run dirs (with checkpoints) are $RUNS/ENV/METHOD-sSEED (default runs); result files are copied to
# $RESULTS/ENV/METHOD-sSEED (default benchmarks/results, the folders precondrl table ENV reads), METHOD being
# PLACEMENT$METHOD_SUFFIX: the table's name of the cell's method (astoria_taxi.sh sets _vin: se_vin-s0), as
# precondrl reproduce names them.
# Extra training flags (e.g. --set batch_size=512) come from $TRAIN_ARGS, extra flags of a resume
# (only --set checkpoint_every=N: a resume trains the run as it was started) from $RESUME_ARGS, extra flags of every
# evaluation (e.g. --env-set KEY=VALUE: SV's grounding on a baseline's weights) from $EVAL_ARGS; $SV_VARIANTS (default "sv")
# lists the verifier variants evaluated on each baseline run; $EVAL_VARIANTS (default none) the suffixes of the
# evaluation-only variants of every run's own weights (astoria_taxi_gnn.sh: "visited", i.e. --placement se_visited).
# $CPU (e.g. CPU=1) pins the cells to that core with taskset: JAX sizes its thread pool by the process's affinity,
# so two Fetch cells pinned to cores 0 and 1 do not contend (2026-12-24, two SE cells: 8.6 env steps/s pinned
# against 7.5 unpinned).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
if [ -n "${CPU:-}" ]; then PY="taskset -c $CPU $PY"; fi
ENV=$1; shift
RES=${RESULTS:-benchmarks/results}/$ENV
for cell in "$@"; do
  IFS=: read -r placement seed steps <<<"$cell"
  run=${RUNS:-runs}/$ENV/$placement${METHOD_SUFFIX:-}-s$seed
  dest=$RES/$placement${METHOD_SUFFIX:-}-s$seed
  if [ -f "$run/meta.json" ] && grep -q '"finished": true' "$run/meta.json"; then
    echo "[$(date +%T)] $cell already trained"
  elif [ -f "$run/config.json" ]; then
    echo "[$(date +%T)] $cell resuming"
    # shellcheck disable=SC2086
    $PY -m precondrl.cli train "$ENV" --placement "$placement" --seed "$seed" --steps "$steps" --out "$run" --resume --no-progress ${RESUME_ARGS:-}
  else
    echo "[$(date +%T)] $cell training"
    # shellcheck disable=SC2086
    $PY -m precondrl.cli train "$ENV" --placement "$placement" --seed "$seed" --steps "$steps" --out "$run" --no-progress ${TRAIN_ARGS:-}
  fi
  # shellcheck disable=SC2086
  $PY -m precondrl.cli eval "$run" ${EPISODES:+--episodes $EPISODES} ${EVAL_ARGS:-}
  if [ "$placement" = baseline ]; then  # SV is the baseline's weights under the verifier
    for sv in ${SV_VARIANTS:-sv}; do
      # shellcheck disable=SC2086
      $PY -m precondrl.cli eval "$run" ${EPISODES:+--episodes $EPISODES} --placement "$sv" ${EVAL_ARGS:-}
    done
  fi
  for v in ${EVAL_VARIANTS:-}; do
    # shellcheck disable=SC2086
    $PY -m precondrl.cli eval "$run" ${EPISODES:+--episodes $EPISODES} --placement "${placement}_$v" ${EVAL_ARGS:-}
  done
  mkdir -p "$dest"
  cp "$run"/config.json "$run"/meta.json "$run"/eval_*.json "$dest/"
  for m in "$run"/metrics.jsonl "$run"/agent/metrics.jsonl; do  # the taxi trainer logs under agent/
    if [ -f "$m" ]; then cp "$m" "$dest/"; fi
  done
  for t in "$run"/trace_*.jsonl; do
    if [ -f "$t" ]; then gzip -c "$t" > "$dest/$(basename "$t").gz"; fi
  done
  echo "[$(date +%T)] $cell done"
done
