"""The paper's result tables, rebuilt from result files (tables only read, never train)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.experiments.registry import get_domain

__all__ = ["CURVE_SOURCES", "METHOD_LABELS", "PAPER_PLACEMENT", "collect_rows", "collect_run_curves", "format_table", "method_label",
           "paper_beside"]

METHOD_LABELS = {
    "baseline": "{pi} (baseline)",
    "sv": "SV: {pi}",
    "sv_block": "SV, block only: {pi}",
    "se": "SE: {pi}",
    "se_targets": "SE + g* targets: {pi}",
    "sl_targets": "SL + g* targets: {pi}",
    "sl": "SL: {pi}",
    "maskable_ppo": "MaskablePPO (sb3-contrib, mask only)",
    "greedy": "greedy geometric walker",
    "dijkstra": "Dijkstra (optimum)",
}


# The paper's placement each method is a variant of (None: a peer or a reference, not a placement).
PAPER_PLACEMENT: dict[str, str | None] = {
    "baseline": "baseline", "sv": "sv", "sv_block": "sv", "se": "se", "se_targets": "se",
    "sl": "sl", "sl_targets": "sl", "maskable_ppo": None, "greedy": None, "dijkstra": None,
}


def method_label(env_id: str, method: str) -> str:
    """A method's row label in ``env_id``'s table (``"SE: PPO + RND"``)."""
    return METHOD_LABELS.get(method, method).format(pi=get_domain(env_id).policy_label)


_label = method_label
_ORDER = list(METHOD_LABELS)
ROUTE_KEYS = ("dijkstra_match", "path_ratio", "spl")


def _eval_files(root: Path, env_id: str) -> list[Path]:
    return sorted(p for p in root.rglob("eval_*.json") if p.is_file())


def collect_rows(env_id: str, results_dir: str | Path = "benchmarks/results", *, reps: int | None = None,
                 seed: int | None = None) -> list[dict[str, Any]]:
    """One row per method: mean +- std and IQM [95 % CI] of success over seeds, return, env steps.

    ``method`` is the exact placement run (e.g. ``se_targets``); ``placement`` is the paper's
    placement it is a variant of (``baseline``, ``sv``, ``se``, ``sl``; None for a peer). Reads
    every ``eval_<placement>.json`` under ``results_dir/<env_id>``; a seed evaluated twice counts
    once (the last file in path order). ``seeds`` and ``success_runs`` list each seed's success;
    ``iqm``, ``ci_low`` and ``ci_high`` are their interquartile mean and its stratified bootstrap
    interval over runs (rliable, :mod:`precondrl.experiments.stats`; ``n_seeds`` runs, seeded by
    ``seed``, ``reps`` replications: the same files give the same interval).
    """
    from precondrl.experiments import stats

    reps = stats.DEFAULT_REPS if reps is None else reps
    seed = stats.DEFAULT_SEED if seed is None else seed
    get_domain(env_id)  # validates the id
    if not Path(results_dir).exists():
        return []
    root = Path(results_dir) / env_id
    per: dict[str, dict[int, dict[str, Any]]] = defaultdict(dict)
    if root.exists():
        for p in _eval_files(root, env_id):
            r = json.loads(p.read_text())
            if r.get("env_id") != env_id:
                continue
            per[r["placement"]][int(r["seed"])] = r
    rows = []
    speed = speedups(collect_curves(env_id, results_dir))
    for method in sorted(per, key=lambda m: _ORDER.index(m) if m in _ORDER else 99):
        by_seed = dict(sorted(per[method].items()))
        res = list(by_seed.values())
        succ = np.array([r["success_rate"] for r in res])
        ci = stats.iqm_interval(succ, reps=reps, seed=seed)
        rows.append({
            "method": method,
            "placement": PAPER_PLACEMENT.get(method),
            "env_steps": int(np.mean([r["env_steps"] for r in res])),
            "success_mean": float(succ.mean()),
            "success_std": float(succ.std(ddof=1)) if len(succ) > 1 else 0.0,
            "norm_return": (float(np.mean([r["norm_return"] for r in res]))
                            if all(r["norm_return"] is not None for r in res) else None),
            "n_seeds": len(res),
            "iqm": ci.point, "ci_low": ci.low, "ci_high": ci.high, "ci_level": ci.confidence,
            "seeds": list(by_seed), "success_runs": succ.tolist(),
            "episodes_per_seed": int(np.mean([r["episodes"] for r in res])),
            "illegal_firings": int(sum(r["trace_counts"].get("illegal", 0) for r in res)),
        })
        if speed:
            rows[-1].update({k: speed.get(method, {}).get(k) for k in (
                "steps_to_80pct", "speedup", "steps_to_level", "speedup_level", "speedup_level_bound")})
        for k in ROUTE_KEYS:  # taxi routing: route quality beside success
            if all(k in r for r in res):
                rows[-1][k] = float(np.nanmean([np.nan if r[k] is None else r[k] for r in res]))
    return rows


#: learning-curve sources in ``metrics.jsonl``, best first: (metric, step key, what it measures)
CURVE_SOURCES: tuple[tuple[str, str, str], ...] = (
    ("success_eval", "global_step", "held-out evaluation success"),
    ("success_recent", "global_step", "training success over the last 100 episodes"),
    ("train_success", "env_steps", "training success per logging interval"),
)


def collect_run_curves(env_id: str, results_dir: str | Path = "benchmarks/results",
                       sources: tuple[tuple[str, str, str], ...] = CURVE_SOURCES[:1],
                       ) -> dict[str, dict[str, list[dict[int, float]]]]:
    """Each run's learning curves: ``{method: {metric: [{step: value}, ...] (one per run)}}``.

    Reads every ``metrics.jsonl`` beside a ``config.json`` of ``env_id`` under
    ``results_dir/<env_id>`` once, taking each ``(metric, step_key, _)`` of ``sources`` the rows
    hold (``success_eval`` at ``global_step`` by default); a baseline run's ``<metric>_sv`` rows
    give an SV curve. Non-finite values (a training success before any episode ended) are left
    out. Runs are in path order.
    """
    root = Path(results_dir) / env_id
    per: dict[str, dict[str, list[dict[int, float]]]] = defaultdict(lambda: defaultdict(list))
    for cfg_path in sorted(root.rglob("config.json")) if root.exists() else []:
        cfg = json.loads(cfg_path.read_text())
        mpath = cfg_path.parent / "metrics.jsonl"
        if cfg.get("env_id") != env_id or not mpath.exists():
            continue
        rows = [json.loads(x) for x in mpath.read_text().splitlines() if x.strip()]
        for metric, step_key, _ in sources:
            for key, method in ((metric, cfg["placement"]), (f"{metric}_sv", "sv")):
                curve = {int(r[step_key]): float(r[key]) for r in rows
                         if step_key in r and isinstance(r.get(key), int | float) and np.isfinite(r[key])}
                if curve:
                    per[method][metric].append(curve)
    return {m: dict(v) for m, v in per.items()}


def collect_curves(env_id: str, results_dir: str | Path = "benchmarks/results") -> dict[str, dict[str, Any]]:
    """Learning curves per method from each run's ``metrics.jsonl`` (``success_eval`` rows).

    Returns ``{method: {"steps": [...], "mean": [...], "std": [...], "n_seeds": k}}`` on the eval
    steps all seeds share; a baseline run's ``success_eval_sv`` rows give the SV curve.
    """
    out: dict[str, dict[str, Any]] = {}
    for method, by_metric in collect_run_curves(env_id, results_dir).items():
        curves = by_metric["success_eval"]
        steps = sorted(set.intersection(*(set(c) for c in curves)))
        vals = np.array([[c[s] for s in steps] for c in curves])
        out[method] = {"steps": steps, "mean": vals.mean(0).tolist(), "std": vals.std(0).tolist(),
                       "n_seeds": len(curves)}
    return out


def speedups(curves: dict[str, dict[str, Any]], fraction: float = 0.8,
             level: float = 0.8) -> dict[str, dict[str, Any]]:
    """Section 4.1: env steps until a method first reaches ``fraction`` x the baseline's final success.

    ``speedup`` = baseline's steps / method's steps (None when either never reaches the threshold).
    When the baseline itself barely learns that threshold is meaningless (every row passes it at
    once), so the same is also measured at an absolute success ``level``: ``steps_to_level`` and
    ``speedup_level``; a baseline that never reaches ``level`` gives the lower bound
    ``baseline's last evaluated step / method's steps`` (``speedup_level_bound`` is then True).
    """
    base = curves.get("baseline")
    if not base or not base["mean"]:
        return {}
    threshold = fraction * base["mean"][-1]

    def first(c: dict[str, Any], at: float) -> float | None:
        return next((float(s) for s, m in zip(c["steps"], c["mean"], strict=True) if m >= at), None)

    b = first(base, threshold) if threshold > 0 else None
    b_level = first(base, level)
    budget = float(base["steps"][-1])
    out: dict[str, dict[str, Any]] = {}
    for method, c in curves.items():
        s = first(c, threshold) if threshold > 0 else None
        s_level = first(c, level)
        out[method] = {"steps_to_80pct": s, "speedup": (b / s) if (b and s) else None, "threshold": threshold,
                       "steps_to_level": s_level, "level": level,
                       "speedup_level": ((b_level or budget) / s_level) if s_level else None,
                       "speedup_level_bound": b_level is None and s_level is not None}
    return out


def plot_curves(env_id: str, curves: dict[str, dict[str, Any]], path: str | Path) -> str:
    """Mean line and std band over seeds per method (the paper's Figure 3a)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for method in sorted(curves, key=lambda m: _ORDER.index(m) if m in _ORDER else 99):
        c = curves[method]
        x, m, sd = np.array(c["steps"]), np.array(c["mean"]), np.array(c["std"])
        ax.plot(x, m, label=f"{_label(env_id, method)} ({c['n_seeds']} seeds)")
        ax.fill_between(x, np.clip(m - sd, 0, 1), np.clip(m + sd, 0, 1), alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{env_id}: success vs env steps (mean +- std)")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return str(path)


def _steps(n: float) -> str:
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


def _num(v: Any, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and v != v) else format(v, fmt)


def _pct(mean: Any, std: Any) -> str:
    if mean is None:
        return "-"
    return f"{100 * mean:.1f}" + ("" if std is None or std != std else f" +- {100 * std:.1f}")


def paper_beside(env_id: str, methods: list[str]) -> dict[str, str]:
    """``{our method: the paper's row printed beside it}``.

    The paper's numbers go beside its own method's row or, when that has no result, beside the
    first variant of the same placement (e.g. SE's beside "SE + g* targets").
    """
    paper = get_domain(env_id).paper
    beside = {m: m for m in methods if m in paper}
    for m in methods:
        fam = PAPER_PLACEMENT.get(m)
        if fam in paper and fam not in beside.values():  # taken when the plain method has a row
            beside[m] = fam
    return beside


def _iqm_cell(r: dict[str, Any]) -> str:
    if r.get("iqm") is None:
        return "-"
    return f"{100 * r['iqm']:.1f} [{100 * r['ci_low']:.1f}, {100 * r['ci_high']:.1f}]"


def format_table(env_id: str, rows: list[dict[str, Any]]) -> str:
    """Our rows beside the paper's, as a plain-text table (IQM [95 % CI] over the row's seeds)."""
    paper = get_domain(env_id).paper
    extra = any("speedup" in r for r in rows)
    route = any("spl" in r for r in rows)
    head = f"{'Method':<38} {'Env-steps':>9} {'Success (%)':>13} {'IQM [95% CI]':>20} {'Norm.ret':>8} {'seeds':>5}"
    if extra:
        head += f" {'to 80%':>7} {'speedup':>7} {'to 80abs':>8} {'speedup':>7}"
    if route:
        head += f" {'Dijk.match':>10} {'path ratio':>10} {'SPL':>5}"
    head += f" | {'paper steps':>11} {'paper success':>13} {'paper ret':>9}"
    lines = [f"{env_id}: ours (left) vs the paper (right)", head, "-" * len(head)]

    def paper_cols(m: str) -> str:
        p = paper.get(m)
        if not p:
            return f" | {'-':>11} {'-':>13} {'-':>9}"
        return (f" | {_steps(p['env_steps']):>11} {_pct(p['success_mean'], p['success_std']):>13} "
                f"{_num(p['norm_return'], '.2f'):>9}")

    beside = paper_beside(env_id, [r["method"] for r in rows])
    for r in rows:
        line = (f"{_label(env_id, r['method']):<38} {_steps(r['env_steps']):>9} "
                f"{_pct(r['success_mean'], r['success_std']):>13} {_iqm_cell(r):>20} {_num(r['norm_return'], '.2f'):>8}"
                f" {r['n_seeds']:>5}")
        if extra:
            to80 = r.get("steps_to_80pct")
            line += f" {(_steps(to80) if to80 else '-'):>7} {_num(r.get('speedup'), '.2f'):>7}"
            lvl, sp = r.get("steps_to_level"), _num(r.get("speedup_level"), ".2f")
            line += f" {(_steps(lvl) if lvl else '-'):>8} {('>=' if r.get('speedup_level_bound') else '') + sp:>7}"
        if route:
            line += (f" {_num(r.get('dijkstra_match'), '.3f'):>10} {_num(r.get('path_ratio'), '.3f'):>10}"
                     f" {_num(r.get('spl'), '.3f'):>5}")
        lines.append(line + paper_cols(beside.get(r["method"], "")))
    for m in paper:
        if m not in beside.values():
            pad = (33 if extra else 0) + (28 if route else 0)
            lines.append(f"{_label(env_id, m):<38} {'(no result yet)':>38}" + " " * (pad + 21) + paper_cols(m))
    if rows:
        lines.append("IQM [95% CI]: interquartile mean of the seeds' success with a stratified bootstrap interval over "
                     "seeds (rliable); with under 4 seeds the IQM trims nothing and equals the mean.")
    return "\n".join(lines)
