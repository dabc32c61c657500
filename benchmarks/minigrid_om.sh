#!/usr/bin/env bash
# ObstructedMaze-1Dlh benchmark cells: the exact commands behind benchmarks/results/minigrid-om-1dlh.
# Usage: bash benchmarks/minigrid_om.sh PLACEMENT:SEED:STEPS...   e.g. se:0:500000 (500 eval episodes each;
# a baseline is also evaluated under SV and under SV without auto-firing)
set -euo pipefail
EPISODES=${EPISODES:-500} SV_VARIANTS=${SV_VARIANTS:-sv sv_block} exec bash "$(dirname "$0")/cells.sh" minigrid-om-1dlh "$@"
