"""The tables of ``precondrl report``.

Each domain's table beside the paper's, its traces' events and audit, and the provenance of every cell.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from typing import Any

from precondrl.experiments.registry import get_domain
from precondrl.experiments.report_data import ReportCell, meta_sessions, method_rank, rule_counts, shown_path, trace_file
from precondrl.experiments.report_render import Block, Table, num, pct, steps_text
from precondrl.experiments.tables import ROUTE_KEYS, method_label, paper_beside

__all__ = ["TRACE_KINDS", "iqm_text", "pct_digits", "provenance_blocks", "table_blocks", "trace_blocks"]

TRACE_KINDS = ("fired", "autofired", "blocked", "illegal", "ambiguous")


def pct_digits(rows: list[dict[str, Any]]) -> int:
    """Decimals of a percentage: 2 where a row's spread would round to 0.0 (e.g. 99.95 +- 0.05 %)."""
    return 2 if any(0 < r["success_std"] < 0.005 or 0 < r["ci_high"] - r["ci_low"] < 0.005 for r in rows) else 1


def iqm_text(r: dict[str, Any], d: int) -> str:
    """A row's ``IQM [low, high]`` in percent with ``d`` decimals."""
    return f"{pct(r['iqm'], d)} [{pct(r['ci_low'], d)}, {pct(r['ci_high'], d)}]"


def table_blocks(env_id: str, rows: list[dict[str, Any]]) -> list[Block]:
    """The paper's table: our rows (with IQM [CI]) beside the paper's numbers."""
    paper = get_domain(env_id).paper
    d = pct_digits(rows)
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
        succ = pct(p["success_mean"]) + ("" if std is None or std != std else f" +- {pct(std)}")
        cells = [steps_text(p["env_steps"]), succ, num(p.get("norm_return"), ".2f")]
        if route:
            cells += [num(p.get("dijkstra_match"), ".3f"), num(p.get("path_ratio"), ".2f"), num(p.get("spl"), ".2f")]
        return cells

    out_rows = []
    for r in rows:
        cells = [method_label(env_id, r["method"]), str(r.get("placement") or "peer / reference"), steps_text(r["env_steps"]),
                 f"{pct(r['success_mean'], d)} +- {pct(r['success_std'], d)}", iqm_text(r, d), str(r["n_seeds"]),
                 num(r["norm_return"], ".2f"), str(r["illegal_firings"])]
        if fetch:
            lvl = steps_text(r.get("steps_to_level"))
            cells += [steps_text(r.get("steps_to_80pct")), num(r.get("speedup"), ".2f"), lvl,
                      ("&ge;" if r.get("speedup_level_bound") else "") + num(r.get("speedup_level"), ".2f")]
        if route:
            cells += [num(r.get(k), ".3f" if k != "path_ratio" else ".5f") for k in ROUTE_KEYS]
        out_rows.append(cells + paper_cells(beside.get(r["method"])))
    n_ours = len(head) - (6 if route else 3)
    at = sum(r.get("setting") == "paper" for r in rows)  # the paper's setups come first: a missing one joins them
    missing = [[method_label(env_id, m) + " (no result yet)"] + ["-"] * (n_ours - 1) + paper_cells(m)
               for m in paper if m not in beside.values()]
    out_rows[at:at] = missing
    n_paper = len(head) - n_ours
    classes = ["", ""] + ["num"] * (n_ours - 2) + ["num paper"] * n_paper
    caption = (f"{env_id}: ours (left) beside the paper (columns 'paper: ...'). n = seeds (runs) per row; IQM = "
               "interquartile mean of the seeds' final success with a 95 % stratified bootstrap interval over seeds "
               "(rliable); with n < 4 the 25 % trimmed mean trims nothing and the IQM equals the mean.")
    return [Table(head, out_rows, caption, classes)]


def trace_blocks(env_id: str, cells: list[ReportCell]) -> list[Block]:
    """Per method and structural rule the events of the final evaluations' traces, and each trace's audit."""
    from precondrl.core.audit import audit_trace, slot_holds

    holds = slot_holds(env_id)
    by_method: dict[str, list[ReportCell]] = defaultdict(list)
    for c in cells:
        by_method[c.method].append(c)
    rule_rows: list[list[str]] = []
    audit_rows: list[list[str]] = []
    for method in sorted(by_method, key=method_rank):
        group = by_method[method]
        per_rule: dict[str, Counter[str]] = defaultdict(Counter)
        texts: dict[str, str] = {}
        traced, events, violations, illegal = 0, 0, 0, 0
        mismatched: list[str] = []
        untraced: list[ReportCell] = []
        for c in group:
            path = trace_file(c)
            if path is None:
                untraced.append(c)
                continue
            counts, t = rule_counts(path)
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
        Table(["Method", "Rule (action: precondition)", "traces", "fired", "auto-fired", "blocked", "illegal",
                "ambiguous"], rule_rows, caption, ["", "", "num", "num", "num", "num", "num", "num"]),
        Table(["Method", "traces / cells", "episodes", "events", "illegal firings (recomputed)", "audit violations",
                "counts match eval"], audit_rows, audit_caption, ["", "num", "num", "num", "num", "num", ""]),
    ]


def provenance_blocks(env_id: str, cells: list[ReportCell]) -> list[Block]:
    """Every cell's run folder, training commits, sessions, CPU and package versions (from its ``meta.json``)."""
    rows = []
    for c in cells:
        sessions = meta_sessions(c.run_dir)
        if not sessions:
            rows.append([method_label(env_id, c.method), str(c.seed), shown_path(c.run_dir), c.eval_path.name,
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
        rows.append([method_label(env_id, c.method), str(c.seed), shown_path(c.run_dir), c.eval_path.name, " ".join(commits),
                     f"{len(sessions)} ({started[0]}" + (f" .. {started[-1]})" if len(started) > 1 else ")"),
                     " / ".join(cpus), str(last.get("python", "-")), packages])
    caption = (f"{env_id}: every cell (method x seed) with the run folder its evaluation file lies in, and from that "
               "run's meta.json: the git commit of each training session (resumes add sessions), the CPU and the "
               "package versions of the last session. SV rows are evaluations of the baseline's weights, so they share "
               "the baseline run's provenance.")
    return [Table(["Method", "Seed", "Run folder", "Eval file", "Training commit(s)", "Sessions (started)", "CPU",
                    "Python", "Packages (last session)"], rows, caption, ["", "num", "", "", "", "", "", "", "small"])]
