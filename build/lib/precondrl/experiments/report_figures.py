"""The figures of ``precondrl report``: performance profiles, learning curves and the precondition BN.

Each figure is a matplotlib figure (the ``Agg`` backend) saved as PNG bytes without a time stamp, so the same
files give the same images.
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.experiments import stats
from precondrl.experiments.registry import get_domain
from precondrl.experiments.report_data import method_rank, report_cells, shown_path
from precondrl.experiments.report_render import Block, Image, Para, Table
from precondrl.experiments.report_sections import iqm_text, pct_digits
from precondrl.experiments.tables import CURVE_SOURCES, collect_run_curves, method_label

__all__ = ["bn_blocks", "colour", "curve_blocks", "fig_png", "pyplot", "stats_blocks"]

_MAX_CURVE_POINTS = 400
_TAUS = np.linspace(0.0, 1.0, 101)


def fig_png(fig: Any) -> bytes:
    """The PNG bytes of a matplotlib figure (no software stamp), the figure closed."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the ``Agg`` backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def colour(method: str) -> Any:
    """The colour of a method in every figure (``tab10`` by its rank)."""
    plt = pyplot()
    return plt.get_cmap("tab10")(method_rank(method) % 10)


def _stat_methods(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows compared with the baseline: the paper's placements and their variants."""
    return [r for r in rows if r.get("placement") in ("sv", "se", "sl")]


def stats_blocks(env_id: str, rows: list[dict[str, Any]], reps: int, seed: int) -> list[Block]:
    """The probability of improvement of each SV, SE and SL row over the baseline, and their performance profiles."""
    base = next((r for r in rows if r["method"] == "baseline"), None)
    compared = _stat_methods(rows)
    blocks: list[Block] = []
    if not compared:
        return [Para(f"{env_id}: no SV, SE or SL rows to compare.")]
    head = ["Method", "n", "IQM % [95 % CI]", "P(method > baseline) [95 % CI]", "n baseline"]
    table_rows = []
    d = pct_digits(rows)
    for r in compared:
        if base is None:
            poi = "- (no baseline row)"
        else:
            iv = stats.probability_of_improvement(r["success_runs"], base["success_runs"], reps=reps, seed=seed)
            poi = f"{iv.point:.2f} [{iv.low:.2f}, {iv.high:.2f}]"
        table_rows.append([method_label(env_id, r["method"]), str(r["n_seeds"]), iqm_text(r, d), poi,
                           "-" if base is None else str(base["n_seeds"])])
    caption = (f"{env_id}: probability of improvement P(X > Y) = P(a run of the method ends with a higher success "
               "rate than a run of the baseline), ties counting one half (rliable.metrics.probability_of_improvement), "
               "with a 95 % bootstrap interval resampling each side's runs independently. Scores: each seed's final "
               "success rate (per-episode successes are 0/1, so their profiles would only restate the mean).")
    if base is None:
        caption += " This domain has no baseline row (the paper compares SV, SE and SL only), so P(X > Y) is not defined."
    blocks.append(Table(head, table_rows, caption, ["", "num", "num", "num", "num"]))
    profiled = ([base] if base else []) + compared
    prof = stats.performance_profiles({r["method"]: r["success_runs"] for r in profiled}, _TAUS, reps=reps, seed=seed)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for r in profiled:
        p = prof[r["method"]]
        c = colour(r["method"])
        ax.step(p.taus, p.fraction, where="post", color=c, label=f"{method_label(env_id, r['method'])} (n={p.n})")
        ax.fill_between(p.taus, p.low, p.high, step="post", color=c, alpha=0.15)
    ax.set_xlabel(r"success-rate threshold $\tau$")
    ax.set_ylabel(r"fraction of runs with success > $\tau$")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{env_id}: performance profiles (95 % CI bands)", fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    blocks.append(Image(f"profile_{env_id}", fig_png(fig), f"performance profiles of {env_id}",
                         f"{env_id}: run-score distributions (rliable.library.create_performance_profile) of each "
                         "seed's final success, with 95 % stratified bootstrap bands."))
    return blocks


def curve_blocks(env_id: str, folder: Path, reps: int, seed: int) -> list[Block]:
    """The learning curves of a domain: success vs env steps per method, mean over runs with a 95 % band."""
    per = collect_run_curves(env_id, folder, CURVE_SOURCES)
    if not per:
        return [Para(f"{env_id}: no metrics.jsonl with a success curve under {shown_path(folder / env_id)}.")]
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.2, 4.2))
    used: dict[str, str] = {}
    lo_step, hi_step = np.inf, 0.0
    for method in sorted(per, key=method_rank):
        metric, label = next((m, lab) for m, _, lab in CURVE_SOURCES if m in per[method])
        runs = per[method][metric]
        steps = sorted(set.intersection(*(set(c) for c in runs)))
        if not steps:
            continue
        if len(steps) > _MAX_CURVE_POINTS:  # thin evenly, keeping the last point
            idx = np.unique(np.linspace(0, len(steps) - 1, _MAX_CURVE_POINTS).round().astype(int))
            steps = [steps[i] for i in idx]
        vals = np.array([[c[s] for s in steps] for c in runs])
        mean, low, high = stats.mean_curve_interval(vals, reps=reps, seed=seed)
        x = np.asarray(steps, dtype=float)
        lo_step, hi_step = min(lo_step, float(x[0])), max(hi_step, float(x[-1]))
        c = colour(method)
        ax.plot(x, mean, color=c, lw=1.4, label=f"{method_label(env_id, method)} (n={len(runs)})")
        ax.fill_between(x, np.clip(low, 0, 1), np.clip(high, 0, 1), color=c, alpha=0.2)
        used[method] = f"{label} (`{metric}`)"
    if hi_step > 0 and lo_step > 0 and hi_step / lo_step > 100:
        ax.set_xscale("log")
    ax.set_xlabel("env steps" + (" (log scale)" if ax.get_xscale() == "log" else ""))
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{env_id}: success vs env steps (mean, 95 % CI over runs)", fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    sources = "; ".join(f"{method_label(env_id, m)}: {s}" for m, s in used.items())
    missing = sorted({c.method for c in report_cells(env_id, folder)} - set(used), key=method_rank)
    note = (f" No curve (evaluated only, e.g. on another method's weights): "
            f"{', '.join(method_label(env_id, m) for m in missing)}.") if missing else ""
    return [Image(f"curves_{env_id}", fig_png(fig), f"learning curves of {env_id}",
                   f"{env_id}: mean over runs on the steps all runs of a method share, band = 95 % stratified bootstrap "
                   f"interval of that mean over runs (rliable). Curves: {sources}.{note}")]


def bn_blocks(env_id: str) -> list[Block]:
    """The domain's precondition BN as the code builds it, drawn, with its structural rules."""
    bn = get_domain(env_id).make_bn()
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(bn.render(str(Path(tmp) / "bn.png"))).read_bytes()
    spec = bn.spec()
    rules = "; ".join(f"{name}: {s['rule']}" for name, s in spec["structural"].items())
    return [Image(f"bn_{env_id}", png, f"precondition BN of {env_id}",
                   f"{env_id}: the precondition BN as the code builds it now (states, predicates, subgoals, structural "
                   f"actions). Structural rules: {rules}.")]
