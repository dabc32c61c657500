"""Table and plot of the NoisyBN study (``noisy_bn.py``'s rows): success and wrong firings vs flip probability.

Usage: python benchmarks/minigrid/noisy_bn_report.py ROWS.json OUT_PREFIX [BASELINE_EVAL.json...]
writes OUT_PREFIX.md (mean +- std over seeds per placement and p) and OUT_PREFIX.png. The baseline's
eval files (a BN-unaware policy: no predicate is read, so no p changes it) are drawn as a reference.
A row's ``label`` is its placement, plus ``(trained at p)`` for runs trained under a NoisyBN.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np


def label(row: dict[str, Any]) -> str:
    trained = row.get("trained_flip_p") or 0.0
    return row["placement"] if not trained else f"{row['placement']} (trained at p={trained:g})"


def summarise(rows: list[dict[str, Any]]) -> dict[tuple[str, float], dict[str, Any]]:
    cells: dict[tuple[str, float], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        cells[(label(r), r["flip_p"])].append(r)
    out = {}
    for key, rs in sorted(cells.items()):
        succ = np.array([r["success_rate"] for r in rs])
        bad = np.array([r["illegal_rate"] for r in rs])
        per_ep = np.array([r["illegal_per_episode"] for r in rs])
        out[key] = {"seeds": sorted(r["seed"] for r in rs), "episodes": rs[0]["episodes"],
                    "success_mean": float(succ.mean()), "success_std": float(succ.std()),
                    "illegal_rate_mean": float(bad.mean()), "illegal_rate_std": float(bad.std()),
                    "illegal_per_episode": float(per_ep.mean())}
    return out


def table(summary: dict[tuple[str, float], dict[str, Any]]) -> str:
    lines = ["| placement | flip p | seeds | episodes/seed | success % | structural actions run with the true rule false % "
             "| per episode |", "|---|---|---|---|---|---|---|"]
    for (name, p), s in summary.items():
        lines.append(f"| {name} | {p:g} | {len(s['seeds'])} | {s['episodes']} | {100 * s['success_mean']:.1f} +- "
                     f"{100 * s['success_std']:.1f} | {100 * s['illegal_rate_mean']:.1f} +- {100 * s['illegal_rate_std']:.1f} "
                     f"| {s['illegal_per_episode']:.2f} |")
    return "\n".join(lines) + "\n"


def plot(summary: dict[tuple[str, float], dict[str, Any]], path: Path, baseline: float | None = None) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    if baseline is not None:
        axes[0].axhline(100 * baseline, ls="--", color="grey", label="baseline, no BN (any p)")
    for name in sorted({n for n, _ in summary}):
        pts = sorted((p, s) for (n, p), s in summary.items() if n == name)
        ps = np.array([p for p, _ in pts])
        for ax, key in zip(axes, ("success", "illegal_rate"), strict=True):
            m = np.array([s[f"{key}_mean"] for _, s in pts]) * 100
            sd = np.array([s[f"{key}_std"] for _, s in pts]) * 100
            ax.plot(ps, m, marker="o", label=name)
            ax.fill_between(ps, m - sd, m + sd, alpha=0.15)
    axes[0].set(xlabel="flip probability p per predicate and step", ylabel="success % (mean +- std over seeds)",
                title="ObstructedMaze-1Dlh under a NoisyBN")
    axes[1].set(xlabel="flip probability p per predicate and step", ylabel="% of structural actions run",
                title="run while the true rule was false")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str]) -> None:
    rows = json.loads(Path(argv[0]).read_text())
    prefix = Path(argv[1])
    summary = summarise(rows)
    evals = [json.loads(Path(f).read_text()) for f in argv[2:]]
    baseline = float(np.mean([e["success_rate"] for e in evals])) if evals else None
    text = table(summary)
    if baseline is not None:
        text += (f"\nReference: the baseline (BN-unaware, reads no predicate, so no p changes it): "
                 f"{100 * baseline:.1f} % over {len(evals)} seeds x {evals[0]['episodes']} episodes.\n")
    prefix.with_suffix(".md").write_text(text)
    plot(summary, prefix.with_suffix(".png"), baseline)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:])
