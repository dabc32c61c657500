"""The paper's result tables, rebuilt from result files (tables only read, never train)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.experiments.registry import get_domain

__all__ = ["METHOD_LABELS", "collect_rows", "format_table"]

METHOD_LABELS = {
    "baseline": "PPO + RND (baseline)",
    "sv": "SV: PPO + RND",
    "se": "SE: PPO + RND",
    "sl": "SL: PPO + RND",
    "maskable_ppo": "MaskablePPO (sb3-contrib, mask only)",
}
_ORDER = list(METHOD_LABELS)


def _eval_files(root: Path, env_id: str) -> list[Path]:
    return sorted(p for p in root.rglob("eval_*.json") if p.is_file())


def collect_rows(env_id: str, results_dir: str | Path = "benchmarks/results") -> list[dict[str, Any]]:
    """One row per method: mean +- std of success over seeds, normalised return, env steps, seeds.

    Reads every ``eval_<placement>.json`` under ``results_dir/<env_id>``; a seed evaluated twice
    counts once (the newest file).
    """
    get_domain(env_id)  # validates the id
    root = Path(results_dir) / env_id
    per: dict[str, dict[int, dict[str, Any]]] = defaultdict(dict)
    if root.exists():
        for p in _eval_files(root, env_id):
            r = json.loads(p.read_text())
            if r.get("env_id") != env_id:
                continue
            per[r["placement"]][int(r["seed"])] = r
    rows = []
    for method in sorted(per, key=lambda m: _ORDER.index(m) if m in _ORDER else 99):
        res = list(per[method].values())
        succ = np.array([r["success_rate"] for r in res])
        rows.append({
            "method": method,
            "env_steps": int(np.mean([r["env_steps"] for r in res])),
            "success_mean": float(succ.mean()),
            "success_std": float(succ.std(ddof=1)) if len(succ) > 1 else 0.0,
            "norm_return": float(np.mean([r["norm_return"] for r in res])),
            "n_seeds": len(res),
            "episodes_per_seed": int(np.mean([r["episodes"] for r in res])),
            "illegal_firings": int(sum(r["trace_counts"].get("illegal", 0) for r in res)),
        })
    return rows


def _steps(n: float) -> str:
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


def format_table(env_id: str, rows: list[dict[str, Any]]) -> str:
    """Our rows beside the paper's, as a plain-text table."""
    paper = get_domain(env_id).paper
    head = f"{'Method':<38} {'Env-steps':>9} {'Success (%)':>13} {'Norm. ret':>9} {'seeds':>5} | " \
           f"{'paper steps':>11} {'paper success':>13} {'paper ret':>9}"
    lines = [f"{env_id}: ours (left) vs the paper (right)", head, "-" * len(head)]
    seen = set()
    for r in rows:
        seen.add(r["method"])
        p = paper.get(r["method"])
        ps = (f"{_steps(p['env_steps']):>11} {100 * p['success_mean']:>6.1f} +- {100 * p['success_std']:<4.1f}"
              f" {p['norm_return']:>9.2f}") if p else f"{'-':>11} {'-':>13} {'-':>9}"
        lines.append(f"{METHOD_LABELS.get(r['method'], r['method']):<38} {_steps(r['env_steps']):>9} "
                     f"{100 * r['success_mean']:>6.1f} +- {100 * r['success_std']:<4.1f} {r['norm_return']:>9.2f} "
                     f"{r['n_seeds']:>5} | {ps}")
    for m, p in paper.items():
        if m not in seen:
            lines.append(f"{METHOD_LABELS.get(m, m):<38} {'(no result yet)':>39} | {_steps(p['env_steps']):>11} "
                         f"{100 * p['success_mean']:>6.1f} +- {100 * p['success_std']:<4.1f} {p['norm_return']:>9.2f}")
    return "\n".join(lines)
