#!/usr/bin/env bash
# Put the committed resumable snapshots (benchmarks/resume/ENV/CELL: config, meta, metrics, checkpoint)
# back under runs/ so that the benchmark queues resume them instead of starting over.
set -euo pipefail
cd "$(dirname "$0")/.."
for d in benchmarks/resume/*/*/; do
  env=$(basename "$(dirname "$d")"); cell=$(basename "$d")
  dest=runs/$env/$cell
  if [ -f "$dest/checkpoint.pt" ] || [ -f "$dest/checkpoint.zip" ]; then
    echo "$dest already has a checkpoint; left as it is"
  else
    mkdir -p "$dest" && cp "$d"* "$dest/" && echo "restored $dest"
  fi
done
