"""What committing a finished cell rebuilds, for every domain: the paper suite's tables and the audit of every trace.

Imported by ``benchmarks/fetch/finish_cell.py`` and ``benchmarks/taxi/finish_cell.py`` (run from the repo root).
"""
import subprocess
import sys
from pathlib import Path

from precondrl.experiments.suite_outputs import write_tables
from precondrl.experiments.suites import Suite, load_suite

RESULTS = Path("benchmarks/results")
SUITE = Path("benchmarks/suites/paper.toml")


def rebuild() -> Suite:
    """Write every env's ``table.txt`` / ``table.json`` and ``benchmarks/audit/results.{json,txt}``; the suite read."""
    suite = load_suite("paper")
    print("tables:", write_tables(list(suite.cells), RESULTS, "paper", suite.banner))
    audit = subprocess.run([sys.executable, "-m", "precondrl.cli", "audit", str(RESULTS), "--out", "benchmarks/audit/results.json"],
                           check=True, capture_output=True, text=True).stdout
    Path("benchmarks/audit/results.txt").write_text(audit)
    print(audit.strip().splitlines()[-1])
    return suite


def seeds_by_method(suite: Suite, env: str) -> dict[str, list[int]]:
    """The suite's seeds of each of ``env``'s table rows (what ``tests/experiments/test_reproduce.py`` pins)."""
    rows: dict[str, list[int]] = {}
    for c in suite.cells:
        if c.env == env:
            rows.setdefault(c.row[2], []).append(c.seed)
    return rows
