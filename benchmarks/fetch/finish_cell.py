"""Commit a finished capture-w15 Fetch cell (``se`` or ``sl``) into the tables: files, suite, tables, curves, audit.

Usage: python benchmarks/fetch/finish_cell.py METHOD SEED [FROM]   (run from the repo root)

FROM (default ``runs/capture/results/fetch-pick-place/METHOD-sSEED``, where ``fetch_capture.sh`` copies a
finished cell) is copied to ``benchmarks/results/fetch-pick-place/METHOD-sSEED``; SEED joins the METHOD cell of
``benchmarks/suites/paper.toml`` (a cell is added under the zone if the suite has none); then the tables
(``table.txt`` / ``table.json``), ``curves.png`` and ``benchmarks/audit/results.{json,txt}`` are rebuilt, and
the lines a person still edits are printed (the suite's pinned rows in ``tests/experiments/test_reproduce.py``,
the READMEs' numbers). Refuses a cell whose run did not finish or whose zone is not capture-w15.
"""
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

from sv_paired import ZONES  # this folder is on sys.path when the script runs

from precondrl.experiments.suite_outputs import write_tables
from precondrl.experiments.suites import load_suite

# the zone's fields that differ from the defaults, as the runs' env_config records them
CAPTURE = {k: getattr(ZONES["capture-w15"], k) for k in ("tau_reach", "tau_below", "tau_above", "window")}
SUITE = Path("benchmarks/suites/paper.toml")
RESULTS = Path("benchmarks/results")


def add_seed(text: str, method: str, seed: int) -> str:
    """``text`` (the suite) with ``seed`` in the fetch-pick-place ``method`` cell's seeds (the cell added if absent)."""
    cell = re.compile(r'(\[\[cells\]\]\nenv = "fetch-pick-place"\nmethod = "' + method + r'"\nseeds = \[)([0-9, ]*)(\])')
    m = cell.search(text)
    if m is None:
        zone = ", ".join(f"{k} = {v}" for k, v in CAPTURE.items())
        block = (f'\n[[cells]]\nenv = "fetch-pick-place"\nmethod = "{method}"\nseeds = [{seed}]\nsteps = 150_000\n'
                 f"env_set = {{ {zone} }}\n")
        at = text.index("\n# Astoria taxi")  # the Fetch cells end where the taxi's comment starts
        return text[:at] + block + text[at:]
    seeds = sorted({int(s) for s in m.group(2).split(",") if s.strip()} | {seed})
    return text[:m.start()] + m.group(1) + ", ".join(map(str, seeds)) + m.group(3) + text[m.end():]


def main() -> None:
    method, seed = sys.argv[1], int(sys.argv[2])
    if method not in ("se", "sl"):
        raise SystemExit(f"finish_cell.py commits se or sl cells, not {method!r} (a baseline's SV needs eval_env_set)")
    src = Path(sys.argv[3]) if len(sys.argv) > 3 else Path(f"runs/capture/results/fetch-pick-place/{method}-s{seed}")
    meta, config = (json.loads((src / f).read_text()) for f in ("meta.json", "config.json"))
    if not meta.get("finished"):
        raise SystemExit(f"{src}: the run did not finish (meta.json has no finished: true)")
    zone = {k: config.get("env_config", {}).get(k) for k in CAPTURE}
    if zone != CAPTURE:
        raise SystemExit(f"{src}: env_config {config.get('env_config')} is not capture-w15 {CAPTURE}")
    dest = RESULTS / "fetch-pick-place" / f"{method}-s{seed}"
    if src.resolve() != dest.resolve():
        shutil.copytree(src, dest, dirs_exist_ok=True)
    SUITE.write_text(add_seed(SUITE.read_text(), method, seed))
    suite = load_suite("paper")
    print("tables:", write_tables(list(suite.cells), RESULTS, "paper", suite.banner))
    subprocess.run([sys.executable, "-m", "precondrl.cli", "plot", "fetch-pick-place"], check=True)
    audit = subprocess.run([sys.executable, "-m", "precondrl.cli", "audit", str(RESULTS), "--out", "benchmarks/audit/results.json"],
                           check=True, capture_output=True, text=True).stdout
    Path("benchmarks/audit/results.txt").write_text(audit)
    print(audit.strip().splitlines()[-1])
    rows: dict[str, list[int]] = {}
    for c in suite.cells:
        if c.env == "fetch-pick-place":
            rows.setdefault(c.method, []).append(c.seed)
    print("now edit: tests/experiments/test_reproduce.py's pinned Fetch rows ->", rows)
    print("and the numbers in README.md, benchmarks/README.md (table block, SE/SL bullets, audit) and docs/experiments.md")


if __name__ == "__main__":
    main()
