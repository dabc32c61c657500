"""Env steps until training success is sustained: the first update after which N consecutive updates
all show >= THRESHOLD success over the last 100 episodes (``charts/success_recent`` in metrics.jsonl;
``success_recent`` in files written before the namespaced keys).

Usage: python benchmarks/sample_efficiency.py RESULTS_DIR [THRESHOLD] [N]
   e.g. python benchmarks/sample_efficiency.py benchmarks/results/minigrid-om-1dlh 0.99 10
"""

import sys
from pathlib import Path

from precondrl.agents.runio import metric_rows

root = Path(sys.argv[1])
thr = float(sys.argv[2]) if len(sys.argv) > 2 else 0.99
n = int(sys.argv[3]) if len(sys.argv) > 3 else 10
for cell in sorted(p for p in root.iterdir() if (p / "metrics.jsonl").exists()):
    rows = metric_rows(cell / "metrics.jsonl")
    ok = [r.get("charts/success_recent", 0.0) >= thr for r in rows]
    first = next((rows[i]["global_step"] for i in range(len(rows) - n + 1) if all(ok[i:i + n])), None)
    print(f"{cell.name:20s} {first if first is not None else 'never'}")
