#!/usr/bin/env bash
# Put the committed resumable snapshots (benchmarks/resume/PATH: config, meta, metrics, checkpoint and,
# for Fetch, the action log; made by snapshot_run.sh) back under runs/PATH, so that the benchmark
# queues resume them instead of starting over.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -d benchmarks/resume ] || { echo "no snapshots in benchmarks/resume"; exit 0; }
find benchmarks/resume -name config.json | while read -r cfg; do
  d=$(dirname "$cfg"); dest=runs/${d#benchmarks/resume/}
  case $d in */agent) continue ;; esac  # the taxi trainer's folder comes with its run
  if [ -f "$dest/checkpoint.pt" ] || [ -f "$dest/checkpoint.zip" ] || [ -f "$dest/agent/checkpoint.pt" ]; then
    echo "$dest already has a checkpoint; left as it is"
  else
    mkdir -p "$dest" && cp -r "$d"/* "$dest/" && echo "restored $dest"
    if [ -f "$dest/agent/checkpoint.pt.gz" ]; then gunzip -f "$dest/agent/checkpoint.pt.gz"; fi
  fi
done
