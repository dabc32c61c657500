#!/usr/bin/env bash
# zone-7 development runs (179 nodes): SE, SV at 100k steps, SL at 200k steps, seed 0
cd "$(dirname "$0")/.."
for cell in se:100000 sv:100000 sl:200000; do
  IFS=: read -r p s <<<"$cell"
  .venv/bin/python benchmarks/astoria.py --graph astoria-zone7 --placement $p --seed 0 --steps $s --out runs/astoria/z7-$p-s0 --set log_every=10000
done
