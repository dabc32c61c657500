#!/usr/bin/env bash
# ObstructedMaze-1Dlh benchmark queue: the exact commands behind benchmarks/results/minigrid-om-1dlh.
# Resumable: a finished cell is skipped, an interrupted one resumes from its checkpoint.
# Usage: bash benchmarks/minigrid_om.sh CELL...   where CELL is PLACEMENT:SEED:STEPS, e.g. se:0:500000
# Run dirs (with checkpoints) live in runs/; result files are copied to benchmarks/results/.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
ENV=minigrid-om-1dlh
RES=benchmarks/results/$ENV
EPISODES=${EPISODES:-500}
for cell in "$@"; do
  IFS=: read -r placement seed steps <<<"$cell"
  run=runs/$ENV/$placement-s$seed
  if [ -f "$run/meta.json" ] && grep -q '"finished": true' "$run/meta.json"; then
    echo "[$(date +%T)] $cell already trained"
  elif [ -f "$run/config.json" ]; then
    echo "[$(date +%T)] $cell resuming"
    $PY -m precondrl.cli train $ENV --placement "$placement" --seed "$seed" --steps "$steps" --out "$run" --resume --no-progress
  else
    echo "[$(date +%T)] $cell training"
    $PY -m precondrl.cli train $ENV --placement "$placement" --seed "$seed" --steps "$steps" --out "$run" --no-progress
  fi
  $PY -m precondrl.cli eval "$run" --episodes "$EPISODES"
  if [ "$placement" = baseline ]; then  # SV is the baseline's weights under the verifier
    $PY -m precondrl.cli eval "$run" --episodes "$EPISODES" --placement sv
  fi
  mkdir -p "$RES/$placement-s$seed"
  cp "$run"/config.json "$run"/meta.json "$run"/metrics.jsonl "$run"/eval_*.json "$RES/$placement-s$seed/"
  for t in "$run"/trace_*.jsonl; do gzip -c "$t" > "$RES/$placement-s$seed/$(basename "$t").gz"; done
  echo "[$(date +%T)] $cell done"
done
