#!/usr/bin/env bash
# One 1M-step Astoria taxi cell (the issue's wall-clock target: SV/SE at 1M steps in <= 30 min on
# 2 cores), same training flags as astoria_taxi.sh. Usage: bash benchmarks/astoria_taxi_1m.sh se 0
# Results: benchmarks/experiments/2026-12-14-taxi-vin-1m/astoria-taxi/PLACEMENT-sSEED (or $RESULTS/astoria-taxi/...),
#   read by precondrl table astoria-taxi --results benchmarks/experiments/2026-12-14-taxi-vin-1m
# (the trainer's own wall_s is in each cell's metrics.jsonl).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
placement=$1 seed=$2
run=runs/astoria-taxi-1m/$placement-s$seed
res=${RESULTS:-benchmarks/experiments/2026-12-14-taxi-vin-1m}/astoria-taxi/$placement-s$seed
# shellcheck source=benchmarks/astoria_taxi.sh
source benchmarks/astoria_taxi.sh  # TAXI_ARGS
if [ -f "$run/config.json" ]; then
  $PY -m precondrl.cli train astoria-taxi --placement "$placement" --seed "$seed" --steps 1000000 --out "$run" --resume --no-progress
else
  # shellcheck disable=SC2086
  $PY -m precondrl.cli train astoria-taxi --placement "$placement" --seed "$seed" --steps 1000000 --out "$run" --no-progress $TAXI_ARGS
fi
$PY -m precondrl.cli eval "$run"
mkdir -p "$res"
cp "$run"/config.json "$run"/meta.json "$run"/eval_*.json "$run"/agent/metrics.jsonl "$res/"
