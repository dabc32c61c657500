#!/usr/bin/env bash
# Wrong grounding on ObstructedMaze-1Dlh: the exact commands behind benchmarks/experiments/2026-12-21-noisy-bn.
# 1. clean SE (0.5M) and SL (0.3M) cells, seeds 0-2 (the SV rows use the 10M baselines' weights, $BASELINES: by
#    default runs/sv-10m/minigrid-om-1dlh/baseline-sS, put back from git with
#    for s in 0 1 2; do d=runs/sv-10m/minigrid-om-1dlh/baseline-s$s; mkdir -p $d; for f in config.json checkpoint.pt; do
#      git show 0700ba4:benchmarks/results/sv-10m/minigrid-om-1dlh/baseline-s$s/$f > $d/$f; done; done);
# 2. every cell evaluated under NoisyBN(p) for p in 0, 0.01, 0.05, 0.1 (100 episodes, seeds 1000000..);
# 3. SE trained under the NoisyBN it is evaluated with (--env-set bn_flip_p=P), as far as time allowed;
# 4. the table and the plot. Resumable: finished cells and evaluated rows are skipped.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
RUNS=${RUNS:-runs/noisy-bn}
OUT=${OUT:-benchmarks/experiments/2026-12-21-noisy-bn}
B=${BASELINES:-runs/sv-10m/minigrid-om-1dlh}
train() {  # PLACEMENT SEED STEPS [extra flags]
  local out=$RUNS/$1-s$2${4:+-${4#*=}}
  if [ -f "$out/meta.json" ] && grep -q '"finished": true' "$out/meta.json"; then return; fi
  if [ -f "$out/config.json" ]; then $PY -m precondrl.cli train minigrid-om-1dlh --out "$out" --resume --no-progress; return; fi
  $PY -m precondrl.cli train minigrid-om-1dlh --placement "$1" --seed "$2" --steps "$3" --out "$out" --no-progress \
      --set async_rollout=true ${4:+--env-set $4}
}
for s in 0 1 2; do train se $s 500000; done
for s in 0 1 2; do train sl $s 300000; done
$PY benchmarks/minigrid/noisy_bn.py $OUT/rows.json 100 0,0.01,0.05,0.1 $B/baseline-s0 $B/baseline-s1 $B/baseline-s2 \
    $RUNS/se-s0 $RUNS/se-s1 $RUNS/se-s2 $RUNS/sl-s0 $RUNS/sl-s1 $RUNS/sl-s2
for p in 0.05 0.01; do for s in 0 1 2; do
  train se $s 500000 bn_flip_p=$p
  $PY benchmarks/minigrid/noisy_bn.py $OUT/rows.json 100 $p $RUNS/se-s$s-$p
done; done
$PY benchmarks/minigrid/noisy_bn_report.py $OUT/rows.json $OUT/noisy_bn benchmarks/results/minigrid-om-1dlh/baseline-s*/eval_baseline.json
