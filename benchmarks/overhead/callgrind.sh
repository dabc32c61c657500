#!/usr/bin/env bash
# BN overhead as instruction counts (valgrind callgrind): deterministic, unaffected by other load.
# SE runs a seeded random navigation sequence; raw replays exactly the actions SE executed (same resets).
# Per-step cost = (Ir at N steps - Ir at 0 steps) / N, so interpreter start-up cancels out.
# WARM=K first runs K random steps on other seeds in both modes (steady state; see replay.py).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PY:-.venv/bin/python}
N=${N:-3000}
export WARM=${WARM:-0}
# no OpenBLAS worker threads: their idle spinning is counted too and varies from run to run (+-2k / step)
export OPENBLAS_NUM_THREADS=1
export PYTHONHASHSEED=0  # string hashes (dict probing) the same in every run
$PY benchmarks/overhead/plan.py
declare -A ir
for mode in raw se; do
  for n in 0 "$N"; do
    valgrind --tool=callgrind --callgrind-out-file=/tmp/cg_${mode}_${n}_w${WARM}.out $PY benchmarks/overhead/replay.py $mode $n >/dev/null 2>&1
    ir[$mode$n]=$(grep -h '^summary:' /tmp/cg_${mode}_${n}_w${WARM}.out | awk '{print $2}')
  done
done
python3 - "${ir[raw0]}" "${ir[raw$N]}" "${ir[se0]}" "${ir[se$N]}" "$N" "$WARM" <<'PY'
import json, sys
r0, rn, s0, sn, n, warm = map(int, sys.argv[1:])
raw, se = (rn - r0) / n, (sn - s0) / n
print(json.dumps({"instructions_per_step_raw": round(raw), "instructions_per_step_se": round(se),
                  "ratio_raw_over_se": round(raw / se, 4), "steps": n, "warm_up_steps": warm}))
PY
