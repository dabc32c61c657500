"""What ``precondrl reproduce`` writes once its cells are done: the tables, the report and its manifest.

:func:`write_tables` writes ``precondrl table ENV`` of each (group, env) as ``table.txt`` and ``table.json`` under
the suite's banner, :func:`write_report` runs ``precondrl report`` and puts the banner under its title, and
:func:`write_manifest` records every cell's outcome, wall clock and CPU seconds in ``RUNS/reproduce-SUITE.json``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from precondrl.experiments.cell_plan import CellJob, CellOutcome
from precondrl.experiments.suites import Cell, Suite

__all__ = ["Summary", "write_manifest", "write_report", "write_tables"]



@dataclass
class Summary:
    """What a ``reproduce`` did: every cell's outcome, the tables and report written, the wall clock."""

    suite: str
    outcomes: list[CellOutcome]
    tables: list[str] = field(default_factory=list)
    report: str | None = None
    wall_s: float = 0.0
    errors: list[str] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        """0 when every cell is done and the outputs were written, else 1."""
        return 1 if self.errors or any(o.status == "failed" for o in self.outcomes) else 0

def write_tables(cells: Iterable[Cell], results: str | Path, suite: str, banner: str | None) -> list[str]:
    """Write ``table.txt`` and ``table.json`` in ``RESULTS/[GROUP/]ENV/`` for every (group, env) of ``cells`` with results.

    ``table.txt`` is ``precondrl table ENV`` under the suite's banner; ``table.json`` the rows, each
    with ``suite`` and ``suite_note``.

    Returns:
        The paths of the text tables written.
    """
    from precondrl.experiments.table_text import format_table
    from precondrl.experiments.tables import collect_rows

    written = []
    for group, env in sorted({(c.group, c.env) for c in cells}):
        root = Path(results) / group if group else Path(results)
        rows = collect_rows(env, root)
        if not rows:
            continue
        text = format_table(env, rows)
        (root / env / "table.txt").write_text((f"{banner}\n" if banner else "") + text + "\n")
        tagged = [{**r, "suite": suite, **({"suite_note": banner} if banner else {})} for r in rows]
        (root / env / "table.json").write_text(json.dumps(tagged, indent=1) + "\n")
        written.append(str(root / env / "table.txt"))
    return written


def _banner_report(page: Path, md: Path, banner: str) -> None:
    """Put the suite's banner under the report's title (HTML page and Markdown)."""
    import html

    text = page.read_text(encoding="utf-8")
    at = text.find("</h1>")
    if at >= 0:
        at += len("</h1>")
        note = f'\n<p class="suite-banner"><strong>{html.escape(banner)}</strong></p>'
        page.write_text(text[:at] + note + text[at:], encoding="utf-8")
    lines = md.read_text(encoding="utf-8").split("\n")
    md.write_text("\n".join([lines[0], "", f"**{banner}**", *lines[1:]]), encoding="utf-8")


def write_report(cells: Iterable[Cell], results: str | Path, out: str | Path, banner: str | None) -> str | None:
    """``precondrl report`` of the cells' envs (those outside a group) from ``results`` into ``out``.

    Returns:
        The page's path, or None when there is no ``precondrl report`` or nothing to report.
    """
    try:
        from precondrl.experiments.report import build_report
    except ImportError:
        return None
    envs = sorted({c.env for c in cells if not c.group and (Path(results) / c.env).is_dir()})
    if not envs:
        return None
    page, md = build_report({env: Path(results) for env in envs}, out)
    if banner:
        _banner_report(Path(page), Path(md), banner)
    return str(page)


def write_manifest(path: Path, suite: Suite, summary: Summary, jobs: Sequence[CellJob], backend: str) -> None:
    """Write ``summary`` to ``path``: the suite, the backend, the wall clock, the outputs and every cell's outcome."""
    states = {j.cell.key: j for j in jobs}
    cells = [{"key": o.key, "planned": states[o.key].state, "status": o.status, "wall_s": o.wall_s, "cpu_s": o.cpu_s,
              "error": o.error, "run": states[o.key].run, "results": states[o.key].dest} for o in summary.outcomes]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"suite": suite.name, "source": suite.source, "banner": suite.banner, "backend": backend,
                                "finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "wall_s": summary.wall_s,
                                "cpu_s": round(sum(o.cpu_s for o in summary.outcomes), 1),
                                "tables": summary.tables, "report": summary.report, "errors": summary.errors,
                                "cells": cells}, indent=1) + "\n")
