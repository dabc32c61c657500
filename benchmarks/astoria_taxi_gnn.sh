#!/usr/bin/env bash
# The taxi's paper rows (sv, se, sl) with the learned message-passing GNN (GoalRefinedMetricGNN, arch=metric refine=8):
# weight-tied message passing over the street graph, a quasimetric readout, TD + HER; no planner in the net.
# Usage: bash benchmarks/astoria_taxi_gnn.sh PLACEMENT:SEED:STEPS...   e.g. se:0:1000000
# Runs in $RUNS (default runs/metric); results in benchmarks/results/astoria-taxi/PLACEMENT-sSEED
# (read by precondrl table astoria-taxi; 5,000 held-out trips per cell, the greedy and Dijkstra rows beside, and
# the variant PLACEMENT_visited: the same weights with a visited set per leg, as the greedy walker has).
# Four goals per TD step, a step every 16 env steps: at the same goal forwards per env step, more and smaller steps
# fit routing better (benchmarks/experiments/2026-12-24-taxi-capacity, "Fewer goals per step").
set -euo pipefail
GNN_ARGS="--set arch=metric refine=8 hidden=32 iterations=6 embed=16 train_every=16 goals_per_batch=4 sweep=true lr=0.001 target_every=10 log_every=50000 checkpoint_every=50000"
RUNS=${RUNS:-runs/metric} TRAIN_ARGS=${TRAIN_ARGS:-$GNN_ARGS} EVAL_VARIANTS=${EVAL_VARIANTS-visited} exec bash "$(dirname "$0")/cells.sh" astoria-taxi "$@"
