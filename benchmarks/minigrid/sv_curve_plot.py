"""Plot (and tabulate) the SV-curve snapshots of benchmarks/minigrid/sv_curve.py over seeds.

Usage: python benchmarks/minigrid/sv_curve_plot.py OUT.png RESULT.jsonl [RESULT.jsonl ...]

Snapshots are matched by position (every seed used the same STEP list); the x value is the mean of
their env steps. Prints a markdown table of mean success per snapshot (per-seed values in brackets) and mean
normalised return.
"""

import json
import sys
from pathlib import Path

import numpy as np

ROWS = (("baseline", "baseline"), ("sv", "SV (auto-fire + block)"), ("sv_block", "SV, blocking only"))


def main() -> None:
    out, files = Path(sys.argv[1]), sys.argv[2:]
    runs = [[json.loads(line) for line in Path(f).read_text().splitlines() if line.strip()] for f in files]
    n = min(len(r) for r in runs)
    steps = np.array([[r[k]["env_steps"] for r in runs] for k in range(n)]).mean(1)
    def metric(name: str) -> dict[str, np.ndarray]:
        return {key: np.array([[r[k][key][name] for r in runs] for k in range(n)]) for key, _ in ROWS}

    succ, ret = metric("success"), metric("norm_return")
    print(f"| env steps | {' | '.join(label for _, label in ROWS)} | norm. return: {' / '.join(k for k, _ in ROWS)} |")
    print("|---|" + "---|" * (len(ROWS) + 1))
    for k in range(n):
        cells = [f"{100 * succ[key][k].mean():.1f} % ({', '.join(f'{100 * v:.1f}' for v in succ[key][k])})"
                 for key, _ in ROWS]
        rets = " / ".join(f"{ret[key][k].mean():.3f}" for key, _ in ROWS)
        print(f"| {steps[k] / 1000:.0f}k | {' | '.join(cells)} | {rets} |")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for key, label in ROWS:
        mean, std = succ[key].mean(1), succ[key].std(1)
        ax.plot(steps, 100 * mean, marker="o", ms=3, label=label)
        ax.fill_between(steps, 100 * (mean - std), 100 * (mean + std), alpha=0.2)
    ax.set_xlabel("baseline env steps")
    ax.set_ylabel("success (%)")
    ax.set_title(f"ObstructedMaze-1Dlh: SV on baseline snapshots ({len(runs)} seeds)")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=120)


if __name__ == "__main__":
    main()
