"""The paper's result tables, rebuilt from result files (tables only read, never train).

Every row has a ``setting``: the paper's own setup (``baseline``, ``sv``, ``se``, ``sl``, by exact
name), a variant of one (``se_targets``, a taxi GoalVIN run ``se_vin``, a taxi run's policy with a
visited set ``se_visited``, ...) or a reference (a peer, or a row that learns nothing: greedy,
Dijkstra, the proportional controller, the untrained GoalVINs). Tables list them in that order under
one heading each. Reference rows are result folders like any run's, written by
:mod:`precondrl.experiments.references` (which says how).
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.agents.runio import metric_key, metric_rows
from precondrl.domains.fetch import SUCCESS_2CM  # the paper's Fetch success: within 0.02 m at episode end
from precondrl.experiments.registry import get_domain

__all__ = ["CURVE_SOURCES", "METHOD_LABELS", "PAPER_METHODS", "PAPER_PLACEMENT", "REFERENCE_METHODS", "SETTINGS",
           "SETTING_HEADINGS", "SUCCESS_2CM", "collect_rows", "collect_run_curves", "eval_method", "format_table",
           "method_index", "method_label", "paper_beside", "plot_curves", "reference_levels", "row_rank", "run_method", "setting_of"]

# Row order: the paper's setups, then the variants, then the references (report.py sorts by this too).
METHOD_LABELS = {
    "baseline": "{pi} (baseline)",
    "sv": "SV: {pi}",
    "se": "SE: {pi}",
    "sl": "SL: {pi}",
    "sv_block": "SV, block only: {pi}",
    "se_targets": "SE + g* targets: {pi}",
    "sl_targets": "SL + g* targets: {pi}",
    "sv_vin": "SV: GoalVIN + HER (variant)",
    "se_vin": "SE: GoalVIN + HER (variant)",
    "sl_vin": "SL: GoalVIN + HER (variant)",
    "sv_visited": "SV + visited set: {pi}",
    "se_visited": "SE + visited set: {pi}",
    "sl_visited": "SL + visited set: {pi}",
    "maskable_ppo": "MaskablePPO (sb3-contrib, mask only)",
    "p_controller_targets": "P-controller on g* targets (no learning)",
    "greedy": "greedy geometric walker + visited set",
    "dijkstra": "Dijkstra (optimum)",
    "vin_untrained": "GoalVIN, untrained (initial costs)",
    "vin_lengths": "GoalVIN, costs = edge lengths",
}


# The paper's placement each method is a variant of (None: a peer or a reference, not a placement).
PAPER_PLACEMENT: dict[str, str | None] = {
    "baseline": "baseline", "sv": "sv", "sv_block": "sv", "se": "se", "se_targets": "se",
    "sl": "sl", "sl_targets": "sl", "sv_vin": "sv", "se_vin": "se", "sl_vin": "sl",
    "sv_visited": "sv", "se_visited": "se", "sl_visited": "sl", "maskable_ppo": None,
    "p_controller_targets": None, "greedy": None, "dijkstra": None, "vin_untrained": None, "vin_lengths": None,
}

#: a row's ``setting``: the paper's own setup, a variant of one, or a reference (a peer or a row with no placement)
SETTINGS = ("paper", "variant", "reference")
SETTING_HEADINGS = {
    "paper": "The paper's setups",
    "variant": "Variants (not the paper's setups)",
    "reference": "References (peers, and what a design gives with no learning)",
}
#: the paper's own setups, by exact method name: ``se`` is the paper's SE and nothing else
PAPER_METHODS = ("baseline", "sv", "se", "sl")
#: rows that are no placement of the BN: a peer (MaskablePPO, which learns with the BN's mask) and
#: rows that learn nothing (the proportional controller, greedy, Dijkstra, the two GoalVINs)
REFERENCE_METHODS = ("maskable_ppo", "p_controller_targets", "greedy", "dijkstra", "vin_untrained", "vin_lengths")
_TAXI_POLICY = {"greedy": "greedy", "dijkstra": "dijkstra", "vin_untrained": "vin", "vin_lengths": "vin"}


def setting_of(method: str) -> str:
    """``"paper"``, ``"variant"`` or ``"reference"`` for a method name (any unknown name is a variant)."""
    if method in PAPER_METHODS:
        return "paper"
    return "reference" if method in REFERENCE_METHODS else "variant"


def method_label(env_id: str, method: str) -> str:
    """A method's row label in ``env_id``'s table (``"SE: PPO + RND"``)."""
    return METHOD_LABELS.get(method, method).format(pi=get_domain(env_id).policy_label)


_label = method_label
_ORDER = list(METHOD_LABELS)
ROUTE_KEYS = ("dijkstra_match", "path_ratio", "spl")


def method_index(method: str) -> int:
    """The position of ``method`` in the tables' order (:data:`METHOD_LABELS`; unknown methods last)."""
    return _ORDER.index(method) if method in _ORDER else len(_ORDER)


def row_rank(method: str) -> tuple[int, int, str]:
    """The sort key of a table row: its setting (paper, variant, reference), then :func:`method_index`, then its name."""
    return SETTINGS.index(setting_of(method)), method_index(method), method


def run_method(env_id: str, placement: str, config: dict[str, Any] | None) -> str:
    """The method name of a ``placement`` evaluated from a run with ``config`` (its ``config.json``).

    On the taxi a run of ``sv``/``se``/``sl`` whose ``agent_config.arch`` is ``"vin"`` (GoalVIN, a
    value-iteration net with a built-in Bellman backup) is the variant ``sv_vin``/``se_vin``/``sl_vin``;
    any other arch (the message-passing GNN, ``"mpnn"``, also when the config does not say) keeps
    the paper's name. Everywhere else the name is the placement itself.
    """
    method_of = get_domain(env_id).method_of
    return placement if method_of is None else method_of(placement, config)


def _read_config(run_dir: Path, cache: dict[Path, dict[str, Any] | None]) -> dict[str, Any] | None:
    if run_dir not in cache:
        p = run_dir / "config.json"
        cache[run_dir] = json.loads(p.read_text()) if p.is_file() else None
    return cache[run_dir]


def eval_method(env_id: str, result: dict[str, Any], eval_path: str | Path,
                configs: dict[Path, dict[str, Any] | None] | None = None) -> str:
    """The method name of one ``eval_*.json`` (``result``, read from ``eval_path``).

    :func:`run_method` of its ``placement`` and the ``config.json`` beside it (``configs``: a cache of the
    configs read, by run folder, shared between calls).
    """
    run_dir = Path(eval_path).parent
    return run_method(env_id, str(result["placement"]), _read_config(run_dir, {} if configs is None else configs))


def _policy(method: str) -> str:
    """The taxi's routing policy of a method: ``gnn``, ``vin``, ``greedy`` or ``dijkstra``."""
    if method in _TAXI_POLICY:
        return _TAXI_POLICY[method]
    return "vin" if method.endswith("_vin") else "gnn"


def _eval_files(root: Path, env_id: str) -> list[Path]:
    return sorted(p for p in root.rglob("eval_*.json") if p.is_file())


def _evaluations(env_id: str, results_dir: str | Path) -> dict[str, dict[int, dict[str, Any]]]:
    """``{method: {seed: eval result}}`` of every ``eval_*.json`` of ``env_id``.

    A seed evaluated twice keeps the last file in path order.
    """
    root = Path(results_dir) / env_id
    per: dict[str, dict[int, dict[str, Any]]] = defaultdict(dict)
    configs: dict[Path, dict[str, Any] | None] = {}
    if root.exists():
        for p in _eval_files(root, env_id):
            r = json.loads(p.read_text())
            if r.get("env_id") != env_id:
                continue
            method = eval_method(env_id, r, p, configs)
            if "env_config" not in r:  # an evaluation written before it recorded its options ran with its run's
                r["env_config"] = (_read_config(p.parent, configs) or {}).get("env_config")
            per[method][int(r["seed"])] = r
    return per


def _row_env_config(res: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The domain options (e.g. Fetch's grasp zone) every seed of a row was evaluated with; None if they differ.

    ``{}`` is the domain's defaults.
    """
    opts = [dict(sorted((r.get("env_config") or {}).items())) for r in res]
    return opts[0] if all(o == opts[0] for o in opts) else None


def _success_2cm(r: dict[str, Any]) -> float | None:
    """One evaluation's share of episodes ending with the cube within 2 cm of the goal, if it recorded it."""
    if isinstance(r.get("success_2cm"), int | float):
        return float(r["success_2cm"])
    dist = r.get("final_distance")
    if isinstance(dist, list) and dist:
        return float(np.mean(np.asarray(dist, dtype=float) < SUCCESS_2CM))
    return None


def collect_rows(env_id: str, results_dir: str | Path = "benchmarks/results", *, reps: int | None = None,
                 seed: int | None = None) -> list[dict[str, Any]]:
    """One row per method: mean +- std and IQM [95 % CI] of success over seeds, return, env steps.

    ``method`` is the exact method (e.g. ``se_targets``; a taxi GoalVIN run of ``se`` is ``se_vin``,
    see :func:`run_method`); ``placement`` is the paper's placement it is a variant of
    (``baseline``, ``sv``, ``se``, ``sl``; None for a reference); ``setting`` says whether it is
    the paper's setup, a variant or a reference (:func:`setting_of`), and rows come in that order.
    Reads every ``eval_<placement>.json`` under ``results_dir/<env_id>``; a seed evaluated twice
    counts once (the last file in path order). ``seeds`` and ``success_runs`` list each seed's
    success; ``iqm``, ``ci_low`` and ``ci_high`` are their interquartile mean and its stratified
    bootstrap interval over runs (rliable, :mod:`precondrl.experiments.stats`; ``n_seeds`` runs,
    seeded by ``seed``, ``reps`` replications: the same files give the same interval).

    ``env_config`` is the domain options (the BN's grounding, e.g. Fetch's grasp zone) the row's
    evaluations ran with, ``{}`` for the domain's defaults and None where its seeds differ
    (``env_config_runs`` lists each seed's); an evaluation file that does not record them ran with
    its run's ``config.json`` ``env_config``.

    Fetch rows add ``success_2cm`` (mean over seeds of the share of episodes whose final cube-goal
    distance is below 0.02 m, the paper's threshold, beside ``success_mean`` at the env's 0.05 m;
    None when a seed's evaluation did not record it) and ``success_2cm_runs``. Taxi rows add
    ``policy`` (``gnn``, ``vin``, ``greedy`` or ``dijkstra``).
    """
    from precondrl.experiments import stats

    reps = stats.DEFAULT_REPS if reps is None else reps
    seed = stats.DEFAULT_SEED if seed is None else seed
    dom = get_domain(env_id)  # validates the id
    if not Path(results_dir).exists():
        return []
    per = _evaluations(env_id, results_dir)
    rows = []
    speed = speedups(collect_curves(env_id, results_dir))
    for method in sorted(per, key=row_rank):
        by_seed = dict(sorted(per[method].items()))
        res = list(by_seed.values())
        succ = np.array([r["success_rate"] for r in res])
        ci = stats.iqm_interval(succ, reps=reps, seed=seed)
        rows.append({
            "method": method,
            "placement": PAPER_PLACEMENT.get(method),
            "setting": setting_of(method),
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
            "env_config": _row_env_config(res),
            "env_config_runs": [r.get("env_config") or {} for r in res],
        })
        if "success_2cm" in dom.table_columns:  # Fetch: the paper's 2 cm success beside the env's 5 cm
            two = [_success_2cm(r) for r in res]
            rows[-1]["success_2cm"] = None if None in two else float(np.mean([t for t in two if t is not None]))
            rows[-1]["success_2cm_runs"] = two
        if "policy" in dom.table_columns:
            rows[-1]["policy"] = _policy(method)
        if speed:
            rows[-1].update({k: speed.get(method, {}).get(k) for k in (
                "steps_to_80pct", "speedup", "steps_to_level", "speedup_level", "speedup_level_bound", "speedup_runs")})
        for k in ROUTE_KEYS:  # taxi routing: route quality beside success
            if all(k in r for r in res):
                rows[-1][k] = float(np.nanmean([np.nan if r[k] is None else r[k] for r in res]))
    return rows


def reference_levels(env_id: str, results_dir: str | Path = "benchmarks/results") -> dict[str, float]:
    """``{reference method: mean success over its seeds}`` (drawn as flat lines by :func:`plot_curves`)."""
    per = _evaluations(env_id, results_dir) if Path(results_dir).exists() else {}
    return {m: float(np.mean([r["success_rate"] for r in by_seed.values()]))
            for m, by_seed in sorted(per.items(), key=lambda kv: row_rank(kv[0])) if setting_of(m) == "reference"}


#: learning-curve sources in ``metrics.jsonl``, best first: (metric's short name, step key, what it measures);
#: the rows hold the metric as ``charts/<name>`` (:func:`precondrl.agents.runio.metric_key`), older files as ``<name>``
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
    hold (``charts/success_eval``, or an older file's ``success_eval``, at ``global_step`` by default:
    :func:`precondrl.agents.runio.metric_rows`); a baseline run's ``<metric>_sv`` rows
    give an SV curve. Non-finite values (a training success before any episode ended) are left
    out. Runs are in path order; a run's method is :func:`run_method` (a taxi GoalVIN run of
    ``se`` is ``se_vin``).
    """
    per: dict[str, dict[str, list[dict[int, float]]]] = defaultdict(lambda: defaultdict(list))
    for method, metric, _seed, curve in _run_curves(env_id, results_dir, sources):
        per[method][metric].append(curve)
    return {m: dict(v) for m, v in per.items()}


def _run_curves(env_id: str, results_dir: str | Path, sources: tuple[tuple[str, str, str], ...],
                ) -> Iterator[tuple[str, str, int | None, dict[int, float]]]:
    """``(method, metric, seed, {step: value})`` of every run's curves, as :func:`collect_run_curves` describes."""
    root = Path(results_dir) / env_id
    for cfg_path in sorted(root.rglob("config.json")) if root.exists() else []:
        cfg = json.loads(cfg_path.read_text())
        mpath = cfg_path.parent / "metrics.jsonl"
        if cfg.get("env_id") != env_id or not mpath.exists():
            continue
        rows = metric_rows(mpath)  # flat (older files) or namespaced keys, read as namespaced
        seed = cfg.get("seed")
        for metric, step_key, _ in sources:
            for key, method in ((metric_key(metric), run_method(env_id, cfg["placement"], cfg)),
                                (f"{metric_key(metric)}_sv", "sv")):
                curve = {int(r[step_key]): float(r[key]) for r in rows
                         if step_key in r and isinstance(r.get(key), int | float) and np.isfinite(r[key])}
                if curve:
                    yield method, metric, None if seed is None else int(seed), curve


def collect_curves(env_id: str, results_dir: str | Path = "benchmarks/results") -> dict[str, dict[str, Any]]:
    """Learning curves per method from each run's ``metrics.jsonl`` (``success_eval`` rows).

    Returns ``{method: {"steps": [...], "mean": [...], "std": [...], "n_seeds": k, "runs": {seed: {step: value}}}}``:
    mean and std on the eval steps all seeds share, and each seed's whole curve; a baseline run's
    ``success_eval_sv`` rows give the SV curve.
    """
    by_method: dict[str, list[tuple[int | None, dict[int, float]]]] = defaultdict(list)
    for method, _metric, seed, curve in _run_curves(env_id, results_dir, CURVE_SOURCES[:1]):
        by_method[method].append((seed, curve))
    out: dict[str, dict[str, Any]] = {}
    for method, runs in by_method.items():
        curves = [c for _, c in runs]
        steps = sorted(set.intersection(*(set(c) for c in curves)))
        vals = np.array([[c[s] for s in steps] for c in curves])
        out[method] = {"steps": steps, "mean": vals.mean(0).tolist(), "std": vals.std(0).tolist(),
                       "n_seeds": len(curves), "runs": {s: c for s, c in runs if s is not None}}
    return out


def speedups(curves: dict[str, dict[str, Any]], fraction: float = 0.8,
             level: float = 0.8) -> dict[str, dict[str, Any]]:
    """Section 4.1: env steps until a method first reaches ``fraction`` x the baseline's final success.

    ``speedup`` = baseline's steps / method's steps (None when either never reaches the threshold).
    When the baseline itself barely learns that threshold is meaningless (every row passes it at
    once), so the same is also measured at an absolute success ``level``: ``steps_to_level`` and
    ``speedup_level``; a baseline that never reaches ``level`` gives the lower bound
    ``baseline's last evaluated step / method's steps`` (``speedup_level_bound`` is then True).

    Per seed (where the curves carry their ``runs``): ``speedup_runs`` pairs each seed of a method
    with the baseline's run of the same seed, both at the same threshold: ``[{"seed", "steps_to_80pct",
    "speedup"}, ...]`` (``speedup`` None where either run never reaches it or the baseline has no such seed).
    """
    base = curves.get("baseline")
    if not base or not base["mean"]:
        return {}
    threshold = fraction * base["mean"][-1]

    def first(c: dict[str, Any], at: float) -> float | None:
        return next((float(s) for s, m in zip(c["steps"], c["mean"], strict=True) if m >= at), None)

    def first_run(curve: dict[int, float] | None) -> float | None:
        return next((float(s) for s in sorted(curve) if curve[s] >= threshold), None) if curve and threshold > 0 else None

    def per_seed(c: dict[str, Any]) -> list[dict[str, Any]]:
        out = []
        for seed, curve in sorted(c.get("runs", {}).items()):
            s, b_s = first_run(curve), first_run(base.get("runs", {}).get(seed))
            out.append({"seed": seed, "steps_to_80pct": s, "speedup": (b_s / s) if (b_s and s) else None})
        return out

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
                       "speedup_level_bound": b_level is None and s_level is not None, "speedup_runs": per_seed(c)}
    return out


def _plot_method(ax: Any, env_id: str, method: str, c: dict[str, Any], **kw: Any) -> None:
    x, m, sd = np.array(c["steps"]), np.array(c["mean"]), np.array(c["std"])
    n = c["n_seeds"]
    line = ax.plot(x, m, label=kw.pop("label", f"{_label(env_id, method)} ({n} seed{'s' if n != 1 else ''})"), **kw)[0]
    ax.fill_between(x, np.clip(m - sd, 0, 1), np.clip(m + sd, 0, 1), alpha=0.2 if not kw else 0.08,
                    color=line.get_color())


def plot_curves(env_id: str, curves: dict[str, dict[str, Any]], path: str | Path,
                references: Mapping[str, float] | None = None) -> str:
    """Mean line and std band over seeds per method: the paper's Figure 3a.

    The paper's setups (baseline, SV, SE, SL) share the first panel; when any variant has a curve
    (``se_targets``, ...) the variants get a second panel, with the baseline's curve repeated there
    (dashed) to compare with. References go in the last panel: those with a curve as curves, and
    each of ``references`` (``{method: success}``, e.g. :func:`reference_levels`; a NaN or None
    value is left out) as a flat dotted line, since they learn nothing.

    Args:
        env_id: the domain (for the row labels).
        curves: :func:`collect_curves`'s output.
        path: the image file to write (its folder is created).
        references: flat reference levels to draw.

    Returns:
        ``str(path)``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list[str]] = {k: [] for k in SETTINGS}
    for method in sorted(curves, key=row_rank):
        groups[setting_of(method)].append(method)
    flat = {m: float(v) for m, v in (references or {}).items() if v is not None and np.isfinite(v)}
    two = bool(groups["variant"])
    fig, axes = plt.subplots(1, 2 if two else 1, figsize=(12.0 if two else 6.4, 4.0), sharey=True, squeeze=False)
    panels = list(axes[0])
    for method in groups["paper"]:
        _plot_method(panels[0], env_id, method, curves[method])
    if two:
        if "baseline" in curves:
            _plot_method(panels[1], env_id, "baseline", curves["baseline"], color="0.5", linestyle="--",
                         label=f"{_label(env_id, 'baseline')} (as on the left)")
        for method in groups["variant"]:
            _plot_method(panels[1], env_id, method, curves[method])
    last = panels[-1]
    for method in groups["reference"]:
        _plot_method(last, env_id, method, curves[method])
    for method, level in flat.items():
        if method not in curves:
            last.axhline(level, linestyle=":", linewidth=1.5, color="k" if len(flat) == 1 else None,
                         label=f"{_label(env_id, method)}: {100 * level:.1f} % (reference)")
    titles = ["the paper's setups", "variants (not the paper's setups)"] if two else ["success vs env steps"]
    for ax, title in zip(panels, titles, strict=True):
        ax.set_xlabel("env steps")
        ax.set_ylim(0, 1.02)
        ax.set_title(f"{env_id}: {title} (mean +- std)", fontsize=10)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="lower right", fontsize=7)
    panels[0].set_ylabel("success rate")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    plt.close(fig)
    return str(path)


def paper_beside(env_id: str, methods: list[str]) -> dict[str, str]:
    """``{our method: the paper's row printed beside it}``.

    Method names are exact: the paper's numbers go beside its own method's row only (the paper's
    SE beside ``se``, never beside a variant such as ``se_targets``); a paper row with no result of
    its own is printed as "(no result yet)".
    """
    paper = get_domain(env_id).paper
    return {m: m for m in methods if m in paper}


def format_table(env_id: str, rows: list[dict[str, Any]]) -> str:
    """Our rows beside the paper's, as a plain-text table (:func:`precondrl.experiments.table_text.format_table`)."""
    from precondrl.experiments.table_text import format_table as text_table

    return text_table(env_id, rows)
