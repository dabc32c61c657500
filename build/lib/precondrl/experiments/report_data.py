"""The result files ``precondrl report`` reads: every evaluation of a domain and the files beside it.

:func:`report_cells` finds each (method, seed)'s ``eval_*.json`` as the tables count them (a taxi GoalVIN run of
``se`` is ``se_vin``); :func:`trace_file`, :func:`rule_counts` and :func:`meta_sessions` read its trace and
its run's ``meta.json``.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from precondrl.core.audit import trace_lines
from precondrl.experiments.tables import eval_method
from precondrl.experiments.tables import method_index as method_rank

__all__ = ["ReportCell", "meta_sessions", "method_rank", "report_cells", "rule_counts", "shown_path", "trace_file"]


def shown_path(path: Path) -> str:
    """A path relative to the working directory when it lies under it, else absolute."""
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path.resolve())


@dataclass


class ReportCell:
    """One evaluation of one seed of one method (an ``eval_<method>.json``)."""

    method: str
    seed: int
    eval_path: Path
    result: dict[str, Any]

    @property
    def run_dir(self) -> Path:
        """The run folder the evaluation file lies in."""
        return self.eval_path.parent


def report_cells(env_id: str, folder: Path) -> list[ReportCell]:
    """Every (method, seed) evaluation, as :func:`~precondrl.experiments.tables.collect_rows` counts them."""
    root = folder / env_id
    per: dict[tuple[str, int], ReportCell] = {}
    configs: dict[Path, dict[str, Any] | None] = {}
    for p in sorted(root.rglob("eval_*.json")) if root.is_dir() else []:
        if not p.is_file():
            continue
        r = json.loads(p.read_text())
        if r.get("env_id") != env_id:
            continue
        method = eval_method(env_id, r, p, configs)  # a taxi GoalVIN run of `se` is `se_vin`, as in the table
        per[(method, int(r["seed"]))] = ReportCell(method, int(r["seed"]), p, r)
    return sorted(per.values(), key=lambda c: (method_rank(c.method), c.seed))


def trace_file(cell: ReportCell) -> Path | None:
    """The trace of an evaluation (its ``trace`` field or ``trace_<method>.jsonl``, gzipped or not), or None."""
    names = [str(cell.result.get("trace") or ""), f"trace_{cell.method}.jsonl"]
    for name in filter(None, names):
        for cand in (cell.run_dir / name, cell.run_dir / f"{name}.gz"):
            if cand.is_file():
                return cand
    return None


def rule_counts(path: Path) -> tuple[dict[str, Counter[str]], dict[str, str]]:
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


def meta_sessions(run_dir: Path) -> list[dict[str, Any]] | None:
    """The training sessions of a run's ``meta.json`` (the taxi trainer's in ``agent/``), or None."""
    for d in (run_dir, run_dir / "agent"):
        p = d / "meta.json"
        if p.is_file():
            sessions = json.loads(p.read_text()).get("sessions")
            return list(sessions) if isinstance(sessions, list) else None
    return None
