"""``precondrl report``: the results of every domain as one self-contained HTML page and Markdown.

The page (``index.html``, every image embedded as a ``data:`` URI, no external resource) and
``report.md`` (images beside it in ``img/``) hold, for each domain read:

* the paper's table rebuilt from the result files, beside the paper's numbers, every row with
  its interquartile mean and 95 % stratified bootstrap interval over runs (rliable);
* the statistics against the baseline: probability of improvement with its interval and
  performance profiles (run-score distributions) of the SV, SE and SL rows;
* learning curves (success vs env steps per placement: mean over runs and a 95 % bootstrap band);
* the domain's precondition BN, drawn from the code;
* the traceability summary: per placement and structural rule, the fired, auto-fired, blocked,
  illegal and ambiguous events of the final evaluations' traces, each trace re-checked by
  :func:`precondrl.core.audit.audit_trace`;
* the provenance of every cell (method x seed): run folder, training commit(s), CPU, package
  versions, from the run's ``meta.json``.

The report only reads result files: it never trains or evaluates. Which folders it read is
stated at the top of the page; :data:`CANONICAL_RESULTS` names the current ones.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
import subprocess
import tempfile
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.core.audit import trace_lines
from precondrl.core.errors import PrecondError
from precondrl.experiments import stats
from precondrl.experiments.registry import DOMAINS, get_domain
from precondrl.experiments.tables import (
    CURVE_SOURCES,
    METHOD_LABELS,
    ROUTE_KEYS,
    collect_rows,
    collect_run_curves,
    eval_method,
    method_label,
    paper_beside,
)

__all__ = ["CANONICAL_RESULTS", "ReportError", "build_report", "resolve_results"]

#: the result folders the current numbers come from: every domain's cells are ``benchmarks/results/<env_id>/
#: <method>-s<seed>/``, the cells ``precondrl table ENV`` reads by default (benchmarks/README.md)
CANONICAL_RESULTS: dict[str, str] = dict.fromkeys(("minigrid-om-1dlh", "fetch-pick-place", "astoria-taxi"),
                                                  "benchmarks/results")
TRACE_KINDS = ("fired", "autofired", "blocked", "illegal", "ambiguous")
_ORDER = list(METHOD_LABELS)
_MAX_CURVE_POINTS = 400
_TAUS = np.linspace(0.0, 1.0, 101)


class ReportError(PrecondError, ValueError):
    """The report cannot be built from what it was given (a missing folder, a bad ENV=DIR)."""


# --------------------------------------------------------------------------- inputs


def resolve_results(specs: Sequence[str] | None) -> dict[str, Path]:
    """``{env_id: results folder}`` from ``--results`` values.

    Args:
        specs: none (the :data:`CANONICAL_RESULTS`), ``DIR`` (every domain from ``DIR/<env_id>``)
            and/or ``ENV=DIR`` (that domain from ``DIR/<env_id>``; later values win).

    Raises:
        ReportError: an unknown ENV, or a folder that does not exist.
    """
    out = {env: Path(d) for env, d in CANONICAL_RESULTS.items()}
    for spec in specs or ():
        env, sep, given = spec.partition("=")
        if not sep:
            out = dict.fromkeys(DOMAINS, Path(spec))
            continue
        if env not in DOMAINS:
            raise ReportError(f"--results {spec!r}: unknown ENV {env!r}; use ENV=DIR with ENV one of {', '.join(DOMAINS)}")
        out[env] = Path(given)
    for env, path in out.items():
        if not path.is_dir():
            raise ReportError(f"results folder {str(path)!r} (for {env}) does not exist; pass --results DIR or "
                              f"--results {env}=DIR with a folder holding {env}/<run>/eval_*.json")
    return out


def _shown(path: Path) -> str:
    """A path relative to the working directory when it lies under it, else absolute."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path.resolve())


@dataclass
class _Cell:
    """One evaluation of one seed of one method (an ``eval_<method>.json``)."""

    method: str
    seed: int
    eval_path: Path
    result: dict[str, Any]

    @property
    def run_dir(self) -> Path:
        return self.eval_path.parent


def _cells(env_id: str, folder: Path) -> list[_Cell]:
    """Every (method, seed) evaluation, as :func:`~precondrl.experiments.tables.collect_rows` counts them."""
    root = folder / env_id
    per: dict[tuple[str, int], _Cell] = {}
    configs: dict[Path, dict[str, Any] | None] = {}
    for p in sorted(root.rglob("eval_*.json")) if root.is_dir() else []:
        if not p.is_file():
            continue
        r = json.loads(p.read_text())
        if r.get("env_id") != env_id:
            continue
        method = eval_method(env_id, r, p, configs)  # a taxi GoalVIN run of `se` is `se_vin`, as in the table
        per[(method, int(r["seed"]))] = _Cell(method, int(r["seed"]), p, r)
    return sorted(per.values(), key=lambda c: (_rank(c.method), c.seed))


def _rank(method: str) -> int:
    return _ORDER.index(method) if method in _ORDER else len(_ORDER)


# --------------------------------------------------------------------------- blocks


@dataclass
class _Table:
    head: list[str]
    rows: list[list[str]]
    caption: str = ""
    classes: list[str] = field(default_factory=list)  # per column: "num" right-aligns


@dataclass
class _Image:
    name: str
    png: bytes
    alt: str
    caption: str


@dataclass
class _Heading:
    level: int
    text: str
    anchor: str


@dataclass
class _Para:
    text: str  # plain text; `code` spans are kept


_Block = _Table | _Image | _Heading | _Para


def _fig_png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colour(method: str) -> Any:
    plt = _pyplot()
    return plt.get_cmap("tab10")(_rank(method) % 10)


def _pct(v: Any, digits: int = 1) -> str:
    return "-" if v is None or (isinstance(v, float) and v != v) else f"{100 * v:.{digits}f}"


def _num(v: Any, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and v != v) else format(v, fmt)


def _steps(n: Any) -> str:
    if n is None or (isinstance(n, float) and n != n):
        return "-"
    if n == 0:
        return "0"
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


# --------------------------------------------------------------------------- sections


def _digits(rows: list[dict[str, Any]]) -> int:
    """Decimals of a percentage: 2 where a row's spread would round to 0.0 (e.g. 99.95 +- 0.05 %)."""
    return 2 if any(0 < r["success_std"] < 0.005 or 0 < r["ci_high"] - r["ci_low"] < 0.005 for r in rows) else 1


def _iqm_text(r: dict[str, Any], d: int) -> str:
    return f"{_pct(r['iqm'], d)} [{_pct(r['ci_low'], d)}, {_pct(r['ci_high'], d)}]"


def _table_blocks(env_id: str, rows: list[dict[str, Any]]) -> list[_Block]:
    """The paper's table: our rows (with IQM [CI]) beside the paper's numbers."""
    paper = get_domain(env_id).paper
    d = _digits(rows)
    fetch = any("speedup" in r for r in rows)
    route = any("spl" in r for r in rows)
    head = ["Method", "Placement", "Env steps", "Success % (mean +- std)", "IQM % [95 % CI]", "n", "Norm. return",
            "Illegal firings"]
    if fetch:
        head += ["to 80 % of baseline", "speed-up", "to 80 % abs.", "speed-up (abs.)"]
    if route:
        head += ["Dijkstra match", "path ratio", "SPL"]
    head += ["paper: env steps", "paper: success %", "paper: norm. return"]
    if route:
        head += ["paper: Dijkstra match", "paper: path ratio", "paper: SPL"]
    beside = paper_beside(env_id, [r["method"] for r in rows])

    def paper_cells(key: str | None) -> list[str]:
        p = paper.get(key or "")
        if not p:
            return ["-"] * (6 if route else 3)
        std = p.get("success_std")
        succ = _pct(p["success_mean"]) + ("" if std is None or std != std else f" +- {_pct(std)}")
        cells = [_steps(p["env_steps"]), succ, _num(p.get("norm_return"), ".2f")]
        if route:
            cells += [_num(p.get("dijkstra_match"), ".3f"), _num(p.get("path_ratio"), ".2f"), _num(p.get("spl"), ".2f")]
        return cells

    out_rows = []
    for r in rows:
        cells = [method_label(env_id, r["method"]), str(r.get("placement") or "peer / reference"), _steps(r["env_steps"]),
                 f"{_pct(r['success_mean'], d)} +- {_pct(r['success_std'], d)}", _iqm_text(r, d), str(r["n_seeds"]),
                 _num(r["norm_return"], ".2f"), str(r["illegal_firings"])]
        if fetch:
            lvl = _steps(r.get("steps_to_level"))
            cells += [_steps(r.get("steps_to_80pct")), _num(r.get("speedup"), ".2f"), lvl,
                      ("&ge;" if r.get("speedup_level_bound") else "") + _num(r.get("speedup_level"), ".2f")]
        if route:
            cells += [_num(r.get(k), ".3f" if k != "path_ratio" else ".5f") for k in ROUTE_KEYS]
        out_rows.append(cells + paper_cells(beside.get(r["method"])))
    n_ours = len(head) - (6 if route else 3)
    for m in paper:
        if m not in beside.values():
            out_rows.append([method_label(env_id, m) + " (no result yet)"] + ["-"] * (n_ours - 1) + paper_cells(m))
    n_paper = len(head) - n_ours
    classes = ["", ""] + ["num"] * (n_ours - 2) + ["num paper"] * n_paper
    caption = (f"{env_id}: ours (left) beside the paper (columns 'paper: ...'). n = seeds (runs) per row; IQM = "
               "interquartile mean of the seeds' final success with a 95 % stratified bootstrap interval over seeds "
               "(rliable); with n < 4 the 25 % trimmed mean trims nothing and the IQM equals the mean.")
    return [_Table(head, out_rows, caption, classes)]


def _stat_methods(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows compared with the baseline: the paper's placements and their variants."""
    return [r for r in rows if r.get("placement") in ("sv", "se", "sl")]


def _stats_blocks(env_id: str, rows: list[dict[str, Any]], reps: int, seed: int) -> list[_Block]:
    base = next((r for r in rows if r["method"] == "baseline"), None)
    compared = _stat_methods(rows)
    blocks: list[_Block] = []
    if not compared:
        return [_Para(f"{env_id}: no SV, SE or SL rows to compare.")]
    head = ["Method", "n", "IQM % [95 % CI]", "P(method > baseline) [95 % CI]", "n baseline"]
    table_rows = []
    d = _digits(rows)
    for r in compared:
        if base is None:
            poi = "- (no baseline row)"
        else:
            iv = stats.probability_of_improvement(r["success_runs"], base["success_runs"], reps=reps, seed=seed)
            poi = f"{iv.point:.2f} [{iv.low:.2f}, {iv.high:.2f}]"
        table_rows.append([method_label(env_id, r["method"]), str(r["n_seeds"]), _iqm_text(r, d), poi,
                           "-" if base is None else str(base["n_seeds"])])
    caption = (f"{env_id}: probability of improvement P(X > Y) = P(a run of the method ends with a higher success "
               "rate than a run of the baseline), ties counting one half (rliable.metrics.probability_of_improvement), "
               "with a 95 % bootstrap interval resampling each side's runs independently. Scores: each seed's final "
               "success rate (per-episode successes are 0/1, so their profiles would only restate the mean).")
    if base is None:
        caption += " This domain has no baseline row (the paper compares SV, SE and SL only), so P(X > Y) is not defined."
    blocks.append(_Table(head, table_rows, caption, ["", "num", "num", "num", "num"]))
    profiled = ([base] if base else []) + compared
    prof = stats.performance_profiles({r["method"]: r["success_runs"] for r in profiled}, _TAUS, reps=reps, seed=seed)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for r in profiled:
        p = prof[r["method"]]
        c = _colour(r["method"])
        ax.step(p.taus, p.fraction, where="post", color=c, label=f"{method_label(env_id, r['method'])} (n={p.n})")
        ax.fill_between(p.taus, p.low, p.high, step="post", color=c, alpha=0.15)
    ax.set_xlabel(r"success-rate threshold $\tau$")
    ax.set_ylabel(r"fraction of runs with success > $\tau$")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{env_id}: performance profiles (95 % CI bands)", fontsize=11)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    blocks.append(_Image(f"profile_{env_id}", _fig_png(fig), f"performance profiles of {env_id}",
                         f"{env_id}: run-score distributions (rliable.library.create_performance_profile) of each "
                         "seed's final success, with 95 % stratified bootstrap bands."))
    return blocks


def _curve_blocks(env_id: str, folder: Path, reps: int, seed: int) -> list[_Block]:
    per = collect_run_curves(env_id, folder, CURVE_SOURCES)
    if not per:
        return [_Para(f"{env_id}: no metrics.jsonl with a success curve under {_shown(folder / env_id)}.")]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.2, 4.2))
    used: dict[str, str] = {}
    lo_step, hi_step = np.inf, 0.0
    for method in sorted(per, key=_rank):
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
        c = _colour(method)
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
    missing = sorted({c.method for c in _cells(env_id, folder)} - set(used), key=_rank)
    note = (f" No curve (evaluated only, e.g. on another method's weights): "
            f"{', '.join(method_label(env_id, m) for m in missing)}.") if missing else ""
    return [_Image(f"curves_{env_id}", _fig_png(fig), f"learning curves of {env_id}",
                   f"{env_id}: mean over runs on the steps all runs of a method share, band = 95 % stratified bootstrap "
                   f"interval of that mean over runs (rliable). Curves: {sources}.{note}")]


def _bn_blocks(env_id: str) -> list[_Block]:
    bn = get_domain(env_id).make_bn()
    with tempfile.TemporaryDirectory() as tmp:
        png = Path(bn.render(str(Path(tmp) / "bn.png"))).read_bytes()
    spec = bn.spec()
    rules = "; ".join(f"{name}: {s['rule']}" for name, s in spec["structural"].items())
    return [_Image(f"bn_{env_id}", png, f"precondition BN of {env_id}",
                   f"{env_id}: the precondition BN as the code builds it now (states, predicates, subgoals, structural "
                   f"actions). Structural rules: {rules}.")]


def _trace_file(cell: _Cell) -> Path | None:
    names = [str(cell.result.get("trace") or ""), f"trace_{cell.method}.jsonl"]
    for name in filter(None, names):
        for cand in (cell.run_dir / name, cell.run_dir / f"{name}.gz"):
            if cand.is_file():
                return cand
    return None


def _rule_counts(path: Path) -> tuple[dict[str, Counter[str]], dict[str, str]]:
    """``({action: Counter(kind)}, {action: rule text})`` of one trace.

    An event counts once per structural action it names; an event that replaced a blocked
    proposal (an auto-firing) also counts ``blocked`` for each blocked name, as the wrappers count.
    """
    counts: dict[str, Counter[str]] = defaultdict(Counter)
    texts: dict[str, str] = {}
    for line in trace_lines(path):
        if not line.strip():
            continue
        e = json.loads(line)
        kind, blocked = e["kind"], list(e.get("blocked", []))
        names = blocked if kind == "blocked" and blocked else list(e.get("structural", []))
        for n in names:
            counts[n][kind] += 1
        if kind != "blocked":
            for n in blocked:
                counts[n]["blocked"] += 1
        texts.update({k: str(v) for k, v in (e.get("rules") or {}).items()})
    return counts, texts


def _trace_blocks(env_id: str, cells: list[_Cell]) -> list[_Block]:
    from precondrl.core.audit import audit_trace, slot_holds

    holds = slot_holds(env_id)
    by_method: dict[str, list[_Cell]] = defaultdict(list)
    for c in cells:
        by_method[c.method].append(c)
    rule_rows: list[list[str]] = []
    audit_rows: list[list[str]] = []
    for method in sorted(by_method, key=_rank):
        group = by_method[method]
        per_rule: dict[str, Counter[str]] = defaultdict(Counter)
        texts: dict[str, str] = {}
        traced, events, violations, illegal = 0, 0, 0, 0
        mismatched: list[str] = []
        untraced: list[_Cell] = []
        for c in group:
            path = _trace_file(c)
            if path is None:
                untraced.append(c)
                continue
            counts, t = _rule_counts(path)
            for k, v in counts.items():
                per_rule[k].update(v)
            texts.update(t)
            audit = audit_trace(path, holds=holds, eval_path=c.eval_path)
            traced += 1
            events += audit.events
            violations += audit.n_violations
            illegal += audit.illegal_firings
            if audit.counts_match is False:
                mismatched.append(f"s{c.seed}")
        label = method_label(env_id, method)
        episodes = sum(int(c.result.get("episodes", 0)) for c in group)
        for rule in sorted(per_rule):
            cnt = per_rule[rule]
            rule_rows.append([label, f"{rule}: {texts.get(rule, '?')}", str(traced)]
                             + [str(cnt.get(k, 0)) for k in TRACE_KINDS])
        if untraced:
            tc: Counter[str] = Counter()
            for c in untraced:
                tc.update({k: int(v) for k, v in (c.result.get("trace_counts") or {}).items() if k in TRACE_KINDS})
            known = set().union(*((c.result.get("trace_counts") or {}).keys() for c in untraced))
            rule_rows.append([label, "(all rules: no trace file, counts from eval_*.json)", "0"]
                             + [str(tc[k]) if k in known else "-" for k in TRACE_KINDS])
        audit_rows.append([label, f"{traced} / {len(group)}", str(episodes), str(events), str(illegal), str(violations),
                           "-" if not traced else ("yes" if not mismatched else f"no ({', '.join(mismatched)})")])
    caption = (f"{env_id}: events of the final evaluations' traces (trace_<method>.jsonl.gz), summed over seeds, per "
               "structural rule. fired: the policy's own structural action ran; auto-fired: the gate fired a legal one "
               "the policy did not propose; blocked: an illegal proposal did not run; illegal: an illegal structural "
               "action ran (SL and unguarded rows only); ambiguous: several were legal and the gate picked none.")
    audit_caption = (f"{env_id}: every trace re-checked from its recorded values by precondrl.core.audit.audit_trace "
                     "(what `precondrl audit` runs): illegal firings recomputed, violations (an event that is not what its "
                     "kind says, or an SV/SE illegal firing) and whether the trace's counts equal its eval file's.")
    return [
        _Table(["Method", "Rule (action: precondition)", "traces", "fired", "auto-fired", "blocked", "illegal",
                "ambiguous"], rule_rows, caption, ["", "", "num", "num", "num", "num", "num", "num"]),
        _Table(["Method", "traces / cells", "episodes", "events", "illegal firings (recomputed)", "audit violations",
                "counts match eval"], audit_rows, audit_caption, ["", "num", "num", "num", "num", "num", ""]),
    ]


def _meta_sessions(run_dir: Path) -> list[dict[str, Any]] | None:
    for d in (run_dir, run_dir / "agent"):
        p = d / "meta.json"
        if p.is_file():
            sessions = json.loads(p.read_text()).get("sessions")
            return list(sessions) if isinstance(sessions, list) else None
    return None


def _provenance_blocks(env_id: str, cells: list[_Cell]) -> list[_Block]:
    rows = []
    for c in cells:
        sessions = _meta_sessions(c.run_dir)
        if not sessions:
            rows.append([method_label(env_id, c.method), str(c.seed), _shown(c.run_dir), c.eval_path.name,
                         "not recorded (no meta.json)", "-", "-", "-", "-"])
            continue
        commits = list(dict.fromkeys(str(s.get("git_commit") or "?")[:10] for s in sessions))
        versions = [dict(s.get("versions") or {}) for s in sessions]
        last = versions[-1]
        cpus = list(dict.fromkeys(str(v.get("cpu", "not recorded")) for v in versions))
        packages = ", ".join(f"{k} {v}" for k, v in last.items() if k not in ("cpu", "python"))
        changed = sorted({k for v in versions[:-1] for k in set(v) | set(last) if v.get(k) != last.get(k)} - {"cpu"})
        if changed:
            packages += f" (earlier sessions differ in: {', '.join(changed)})"
        started = [str(s.get("started", "?")) for s in sessions]
        rows.append([method_label(env_id, c.method), str(c.seed), _shown(c.run_dir), c.eval_path.name, " ".join(commits),
                     f"{len(sessions)} ({started[0]}" + (f" .. {started[-1]})" if len(started) > 1 else ")"),
                     " / ".join(cpus), str(last.get("python", "-")), packages])
    caption = (f"{env_id}: every cell (method x seed) with the run folder its evaluation file lies in, and from that "
               "run's meta.json: the git commit of each training session (resumes add sessions), the CPU and the "
               "package versions of the last session. SV rows are evaluations of the baseline's weights, so they share "
               "the baseline run's provenance.")
    return [_Table(["Method", "Seed", "Run folder", "Eval file", "Training commit(s)", "Sessions (started)", "CPU",
                    "Python", "Packages (last session)"], rows, caption, ["", "num", "", "", "", "", "", "", "small"])]


# --------------------------------------------------------------------------- rendering


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def _inline(text: str) -> str:
    """HTML-escape ``text``, keeping `code` spans and the &ge; entity."""
    parts = re.split(r"(`[^`]+`)", text)
    out = []
    for p in parts:
        if p.startswith("`") and p.endswith("`") and len(p) > 1:
            out.append(f"<code>{html.escape(p[1:-1])}</code>")
        else:
            out.append(html.escape(p).replace("&amp;ge;", "&ge;"))
    return "".join(out)


_CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; margin: 2em auto; max-width: 1500px;
       padding: 0 1.5em; color: #1a202c; line-height: 1.45; }
h1 { border-bottom: 2px solid #2b6cb0; padding-bottom: .3em; }
h2 { border-bottom: 1px solid #cbd5e0; padding-bottom: .2em; margin-top: 2em; }
table { border-collapse: collapse; margin: .5em 0 1.5em; font-size: 13px; }
th, td { border: 1px solid #cbd5e0; padding: 3px 7px; vertical-align: top; }
th { background: #edf2f7; text-align: left; }
td.num { text-align: right; white-space: nowrap; }
td.small { font-size: 11px; max-width: 520px; }
td.paper { background: #fffaf0; }
caption { caption-side: bottom; text-align: left; font-size: 12px; color: #4a5568; padding-top: 4px; max-width: 1100px; }
figure { margin: 1em 0 2em; }
figure img { max-width: 100%; border: 1px solid #e2e8f0; }
figcaption { font-size: 12px; color: #4a5568; max-width: 1000px; }
code { background: #edf2f7; padding: 0 3px; border-radius: 3px; }
nav ul { columns: 2; }
"""

# The page checks its own images once loaded; a headless browser reads the result from <body>.
_JS = """
window.addEventListener("load", function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  document.body.setAttribute("data-images", ok + "/" + imgs.length);
  document.body.setAttribute("data-report-ready", ok === imgs.length ? "ok" : "broken-images");
});
"""


def _html(title: str, blocks: list[_Block]) -> str:
    toc = [b for b in blocks if isinstance(b, _Heading) and b.level == 2]
    out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
           f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style>", "</head>", "<body>",
           f"<h1>{html.escape(title)}</h1>"]
    first_h2 = True
    for b in blocks:
        if isinstance(b, _Heading):
            if b.level == 2 and first_h2:
                out.append("<nav><strong>Contents</strong><ul>"
                           + "".join(f'<li><a href="#{h.anchor}">{html.escape(h.text)}</a></li>' for h in toc)
                           + "</ul></nav>")
                first_h2 = False
            out.append(f'<h{b.level} id="{b.anchor}">{html.escape(b.text)}</h{b.level}>')
        elif isinstance(b, _Para):
            out.append(f"<p>{_inline(b.text)}</p>")
        elif isinstance(b, _Table):
            cls = b.classes or [""] * len(b.head)
            out.append("<table>")
            if b.caption:
                out.append(f"<caption>{_inline(b.caption)}</caption>")
            out.append("<thead><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in b.head) + "</tr></thead><tbody>")
            for r in b.rows:
                out.append("<tr>" + "".join(
                    f'<td class="{cls[i]}">{_inline(v)}</td>' if i < len(cls) and cls[i] else f"<td>{_inline(v)}</td>"
                    for i, v in enumerate(r)) + "</tr>")
            out.append("</tbody></table>")
        else:
            data = base64.b64encode(b.png).decode("ascii")
            out.append(f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(b.alt)}">'
                       f"<figcaption>{_inline(b.caption)}</figcaption></figure>")
    out += [f"<script>{_JS}</script>", "</body>", "</html>"]
    return "\n".join(out) + "\n"


def _md_cell(text: str) -> str:
    return text.replace("|", "\\|").replace("&ge;", ">=").replace("\n", " ")


def _markdown(title: str, blocks: list[_Block]) -> str:
    out = [f"# {title}", ""]
    for b in blocks:
        if isinstance(b, _Heading):
            out += ["#" * b.level + " " + b.text, ""]
        elif isinstance(b, _Para):
            out += [b.text.replace("&ge;", ">="), ""]
        elif isinstance(b, _Table):
            out.append("| " + " | ".join(_md_cell(h) for h in b.head) + " |")
            out.append("|" + "|".join("---:" if i < len(b.classes) and "num" in b.classes[i].split() else "---"
                                      for i in range(len(b.head))) + "|")
            out += ["| " + " | ".join(_md_cell(v) for v in r) + " |" for r in b.rows]
            out += ["", f"*{_md_cell(b.caption)}*" if b.caption else "", ""]
        else:
            out += [f"![{b.alt}](img/{b.name}.png)", "", f"*{_md_cell(b.caption)}*", ""]
    return "\n".join(out).rstrip() + "\n"


# --------------------------------------------------------------------------- assembly


def _git(*args: str) -> str | None:
    try:
        res = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True, text=True,
                             timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def _header_blocks(results: Mapping[str, Path], present: list[str], reps: int, seed: int) -> list[_Block]:
    commit = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    where = "unknown commit (not a git checkout)" if commit is None else f"commit `{commit[:12]}`" + (
        " with uncommitted changes in the working tree" if dirty else "")
    tools = ", ".join(f"{n} {_version(n)}" for n in ("precondrl", "rliable", "numpy", "matplotlib"))
    folders = "; ".join(f"{env}: `{_shown(results[env] / env)}`" + ("" if env in present else " (no results)")
                        for env in results)
    return [
        _Para(f"Built by `precondrl report` from the result files only (nothing is trained or evaluated) at {where}, "
              f"with {tools}. Folders read: {folders}."),
        _Para(f"Statistics: IQM = interquartile (25 % trimmed) mean over runs, 95 % stratified bootstrap percentile "
              f"intervals ({reps} replications, seed {seed}: the same files give the same intervals) from rliable "
              "(Agarwal et al., 2021). Runs are seeds; most cells have n = 3, where the IQM trims nothing (it equals "
              "the mean) and an interval is spanned by at most 10 distinct resamples, so read them with their n."),
    ]


def build_report(results: Mapping[str, str | Path] | None = None, out: str | Path = "benchmarks/report", *,
                 reps: int = stats.DEFAULT_REPS, seed: int = stats.DEFAULT_SEED) -> tuple[Path, Path]:
    """Write ``index.html`` (self-contained) and ``report.md`` (+ ``img/``) into ``out``.

    Args:
        results: ``{env_id: results folder}`` (the folder holds ``<env_id>/<run>/eval_*.json``);
            default :data:`CANONICAL_RESULTS`. Domains left out are not reported.
        out: output folder (created).
        reps: bootstrap replications of every interval.
        seed: bootstrap seed.

    Returns:
        The paths of ``index.html`` and ``report.md``.

    Raises:
        ReportError: an unknown ENV id, a missing folder, or no results for any domain.
    """
    folders = {env: Path(d) for env, d in (CANONICAL_RESULTS if results is None else results).items()}
    for env, d in folders.items():
        if env not in DOMAINS:
            raise ReportError(f"unknown ENV {env!r} in the results map; ENV ids are {', '.join(DOMAINS)}")
        if not d.is_dir():
            raise ReportError(f"results folder {str(d)!r} (for {env}) does not exist; pass an existing folder")
    cells = {env: _cells(env, d) for env, d in folders.items()}
    present = [env for env in folders if cells[env]]
    if not present:
        raise ReportError("no eval_<placement>.json for any domain under " + ", ".join(
            f"{_shown(d / env)}" for env, d in folders.items()) + "; train and evaluate first (precondrl train / eval), "
            "or pass --results DIR")
    rows = {env: collect_rows(env, folders[env], reps=reps, seed=seed) for env in present}
    absent = [env for env in folders if env not in present]

    def section(title: str, per_domain: Any) -> list[_Block]:
        blocks: list[_Block] = [_Heading(2, title, _slug(title))]
        for env in present:
            blocks.append(_Heading(3, f"{title}: {env}", _slug(f"{title}-{env}")))
            blocks += per_domain(env)
        blocks += [_Para(f"{env}: no results under `{_shown(folders[env] / env)}`.") for env in absent]
        return blocks

    blocks = _header_blocks(folders, present, reps, seed)
    blocks += section("Tables beside the paper", lambda env: _table_blocks(env, rows[env]))
    blocks += section("Statistics against the baseline", lambda env: _stats_blocks(env, rows[env], reps, seed))
    blocks += section("Learning curves", lambda env: _curve_blocks(env, folders[env], reps, seed))
    blocks += section("Precondition BNs", _bn_blocks)
    blocks += section("Traceability", lambda env: _trace_blocks(env, cells[env]))
    blocks += section("Provenance", lambda env: _provenance_blocks(env, cells[env]))

    title = "precondrl: results report (SV, SE, SL beside the paper)"
    out_dir = Path(out)
    img = out_dir / "img"
    img.mkdir(parents=True, exist_ok=True)
    names = {f"{b.name}.png" for b in blocks if isinstance(b, _Image)}
    for old in img.glob("*.png"):  # images of domains no longer reported
        if old.name not in names:
            old.unlink()
    for b in blocks:
        if isinstance(b, _Image):
            (img / f"{b.name}.png").write_bytes(b.png)
    page, md = out_dir / "index.html", out_dir / "report.md"
    page.write_text(_html(title, blocks), encoding="utf-8")
    md.write_text(_markdown(title, blocks), encoding="utf-8")
    return page, md
