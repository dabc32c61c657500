"""The plain-text table of ``precondrl table ENV``: our rows beside the paper's, one heading per setting.

:func:`format_table` lays out the rows :func:`~precondrl.experiments.tables.collect_rows` gathers: fixed-width
columns for ours (left) and the paper's (right), the optional columns a domain's rows show (:class:`_Columns`),
and the paper's rows we have no result of as "(no result yet)".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from precondrl.experiments.registry import get_domain
from precondrl.experiments.tables import SETTING_HEADINGS, SETTINGS, paper_beside, row_rank, setting_of
from precondrl.experiments.tables import method_label as _label

__all__ = ["format_table"]


def _steps(n: float) -> str:
    return f"{n / 1e6:.2f}M" if n >= 1e6 else f"{n / 1e3:.0f}k"


def _num(v: Any, fmt: str) -> str:
    return "-" if v is None or (isinstance(v, float) and v != v) else format(v, fmt)


def _pct(mean: Any, std: Any = None) -> str:
    """A fraction in % (``+- std`` when given); ``-`` for a missing or NaN value."""
    if mean is None or mean != mean:
        return "-"
    return f"{100 * mean:.1f}" + ("" if std is None or std != std else f" +- {100 * std:.1f}")


def _iqm_cell(r: dict[str, Any]) -> str:
    if r.get("iqm") is None:
        return "-"
    return f"{100 * r['iqm']:.1f} [{100 * r['ci_low']:.1f}, {100 * r['ci_high']:.1f}]"


@dataclass(frozen=True)
class _Columns:
    """The optional columns of a plain-text table: which of them a domain's rows show."""

    fetch: bool  # success at the paper's 0.02 m
    taxi: bool  # the routing policy
    extra: bool  # steps to 80 % and the speed-ups
    route: bool  # the route metrics (ours and the paper's)


def _table_head(cols: _Columns) -> tuple[str, int]:
    """The header line of a plain-text table and the width of our (left) half."""
    head = f"{'Method':<38} {'Env-steps':>9} {'Success (%)':>13}"
    if cols.fetch:
        head += f" {'2cm (%)':>7}"
    head += f" {'IQM [95% CI]':>20} {'Norm.ret':>8} {'seeds':>5}"
    if cols.taxi:
        head += f" {'policy':>8}"
    if cols.extra:
        head += f" {'to 80%':>7} {'speedup':>7} {'to 80abs':>8} {'speedup':>7}"
    if cols.route:
        head += f" {'Dijk. (%)':>10} {'path ratio':>10} {'SPL':>5}"
    ours_width = len(head)
    head += f" | {'paper steps':>11} {'paper success':>13} {'paper ret':>9}"
    if cols.route:
        head += f" {'paper Dijk.':>11} {'paper ratio':>11} {'paper SPL':>9}"
    return head, ours_width


def _paper_cols(p: dict[str, Any] | None, route: bool) -> str:
    """The paper's (right) half of a line: its steps, success and return (and route metrics), ``-`` without a row."""
    if not p:
        return f" | {'-':>11} {'-':>13} {'-':>9}" + (f" {'-':>11} {'-':>11} {'-':>9}" if route else "")
    out = (f" | {_steps(p['env_steps']):>11} {_pct(p['success_mean'], p['success_std']):>13} "
           f"{_num(p['norm_return'], '.2f'):>9}")
    if route:
        out += (f" {_pct(p.get('dijkstra_match')):>11} {_num(p.get('path_ratio'), '.2f'):>11}"
                f" {_num(p.get('spl'), '.2f'):>9}")
    return out


def _speedup_cols(r: dict[str, Any]) -> str:
    """A Fetch row's steps to 80 % of the baseline and to the absolute level, with their speed-ups."""
    to80 = r.get("steps_to_80pct")
    line = f" {(_steps(to80) if to80 else '-'):>7} {_num(r.get('speedup'), '.2f'):>7}"
    lvl, sp = r.get("steps_to_level"), _num(r.get("speedup_level"), ".2f")
    return line + f" {(_steps(lvl) if lvl else '-'):>8} {('>=' if r.get('speedup_level_bound') else '') + sp:>7}"


def _row_line(env_id: str, r: dict[str, Any], cols: _Columns) -> str:
    """Our (left) half of a row's line."""
    line = f"{_label(env_id, r['method']):<38} {_steps(r['env_steps']):>9} {_pct(r['success_mean'], r['success_std']):>13}"
    if cols.fetch:
        line += f" {_pct(r.get('success_2cm')):>7}"
    line += f" {_iqm_cell(r):>20} {_num(r['norm_return'], '.2f'):>8} {r['n_seeds']:>5}"
    if cols.taxi:
        line += f" {r.get('policy') or '-':>8}"
    if cols.extra:
        line += _speedup_cols(r)
    if cols.route:
        line += (f" {_pct(r.get('dijkstra_match')):>10} {_num(r.get('path_ratio'), '.3f'):>10}"  # in %, as the paper's
                 f" {_num(r.get('spl'), '.3f'):>5}")
    return line


def _setting_methods(rows: list[dict[str, Any]], setting: str, paper: dict[str, Any], beside: dict[str, str]) -> list[str]:
    """The methods under one setting's heading; the paper's rows we have no result of sit in the paper's order."""
    methods = [r["method"] for r in rows if r.get("setting", setting_of(r["method"])) == setting]
    if setting == "paper":
        methods += [m for m in paper if m not in beside.values() and m not in methods]
        methods.sort(key=row_rank)
    return methods


def _short(env_id: str, method: str) -> str:
    """A method's label up to its colon (``SV``, ``SE + g* targets``), for footnotes."""
    return _label(env_id, method).split(":")[0]


def _options_text(opts: dict[str, Any] | None) -> str:
    if opts is None:
        return "differs between its seeds (see env_config_runs in --json)"
    return " ".join(f"{k}={v}" for k, v in opts.items()) if opts else "the domain's defaults"


def _options_notes(env_id: str, rows: list[dict[str, Any]]) -> list[str]:
    """Footnotes on the domain options (the BN's grounding) the rows ran with, where any row left the defaults.

    A warning line says when the paper's BN rows (SV, SE, SL) were not all evaluated with one BN.
    """
    if all(r.get("env_config", {}) == {} for r in rows):
        return []
    groups: dict[str, list[str]] = {}
    for r in rows:
        groups.setdefault(_options_text(r.get("env_config", {})), []).append(_short(env_id, r["method"]))
    lines = [f"Domain options (the BN's grounding): {', '.join(ms)}: {text}." for text, ms in groups.items()]
    bn_rows = {_options_text(r.get("env_config", {})) for r in rows
               if r.get("setting") == "paper" and r["method"] in ("sv", "se", "sl")}
    if len(bn_rows) > 1:
        lines.append("Warning: the paper's SV, SE and SL rows were not evaluated with one BN: compare them with care.")
    return lines


def _speedup_notes(env_id: str, rows: list[dict[str, Any]]) -> list[str]:
    """One footnote with each seed's speed-up against the baseline run of the same seed, where the rows have them."""
    parts = []
    for r in rows:
        runs = r.get("speedup_runs") or []
        if r["method"] != "baseline" and runs:
            seeds = ", ".join(f"s{x['seed']} {_num(x['speedup'], '.2f')}" for x in runs)
            parts.append(f"{_short(env_id, r['method'])}: {seeds}")
    if not parts:
        return []
    return ["Speed-up per seed (the baseline run of the same seed / the method's env steps to the same 80 % "
            "threshold; '-': one of the two never reached it): " + "; ".join(parts) + "."]


def format_table(env_id: str, rows: list[dict[str, Any]]) -> str:
    """Our rows beside the paper's, as a plain-text table (IQM [95 % CI] over the row's seeds).

    Rows are grouped under one heading each: the paper's setups (with a "(no result yet)" line
    for a paper row we have no result of), then the variants, then the references. Fetch adds the
    success at the paper's 0.02 m (``2cm (%)``, "-" for an evaluation that did not record it), the
    taxi the routing policy and the paper's route metrics. Where a row ran with other domain
    options than the defaults (the BN's grounding), footnotes say which rows ran with which.
    """
    dom = get_domain(env_id)
    paper = dom.paper
    cols = _Columns(fetch="success_2cm" in dom.table_columns, taxi="policy" in dom.table_columns,
                    extra=any("speedup" in r for r in rows), route=any("spl" in r for r in rows))
    head, ours_width = _table_head(cols)
    lines = [f"{env_id}: ours (left) vs the paper (right)", head, "-" * len(head)]
    beside = paper_beside(env_id, [r["method"] for r in rows])
    by_method = {r["method"]: r for r in rows}
    for setting in SETTINGS:
        methods = _setting_methods(rows, setting, paper, beside)
        if not methods:
            continue
        lines.append(f"-- {SETTING_HEADINGS[setting]} --")
        for m in methods:
            if m in by_method:
                lines.append(_row_line(env_id, by_method[m], cols) + _paper_cols(paper.get(beside.get(m, "")), cols.route))
            else:
                lines.append(f"{_label(env_id, m):<38} {'(no result yet)':>38}".ljust(ours_width)
                             + _paper_cols(paper.get(m), cols.route))
    if rows:
        lines.append("IQM [95% CI]: interquartile mean of the seeds' success with a stratified bootstrap interval over "
                     "seeds (rliable); with under 4 seeds the IQM trims nothing and equals the mean.")
    if cols.fetch and rows:
        lines.append("Success (%): the env's is_success (cube within 0.05 m of the goal at the last step); 2cm (%): "
                     "within 0.02 m, the paper's threshold ('-': the evaluation did not record the final distance).")
    return "\n".join(lines + _speedup_notes(env_id, rows) + _options_notes(env_id, rows))
