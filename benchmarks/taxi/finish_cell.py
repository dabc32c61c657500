"""Commit a finished taxi GNN cell (``astoria_taxi_gnn.sh``) into the tables: files, suite, pinned rows, tables, audit.

Usage: python benchmarks/taxi/finish_cell.py METHOD SEED [FROM]   (run from the repo root)

METHOD is ``sv``, ``se`` or ``sl``. FROM (default ``benchmarks/results/astoria-taxi/METHOD-sSEED``, where
``astoria_taxi_gnn.sh`` copies a finished cell; give the folder of a clone that trained it) is copied to
``benchmarks/results/astoria-taxi/METHOD-sSEED`` with its gzipped traces (its own row's and its
variants', ``METHOD_visited``). SEED joins the METHOD cell of
``benchmarks/suites/paper.toml`` whose ``set`` has ``arch = "metric"`` (the learned GNN's; the GoalVIN variants'
cells are left alone) and the suite's pinned rows in ``tests/experiments/test_reproduce.py``. Then the tables and
``benchmarks/audit/results.{json,txt}`` are rebuilt (``benchmarks/finish.py``) and the numbers a person still
edits are listed. Refuses a run that did not finish, or one whose agent config differs from the suite cell's
``set`` or steps.
"""
import json
import re
import shutil
import sys
from pathlib import Path
from typing import Any

from precondrl.experiments.suites import load_suite

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from finish import RESULTS, SUITE, rebuild, seeds_by_method  # noqa: E402 (benchmarks/finish.py)

ENV = "astoria-taxi"
TEST = Path("tests/experiments/test_reproduce.py")


def gnn_cell(method: str) -> Any:
    """The suite's first ``method`` cell of the learned GNN (``arch = "metric"``): its set and steps."""
    for c in load_suite("paper").cells:
        if c.env == ENV and c.method == method and c.overrides.get("arch") == "metric":
            return c
    raise SystemExit(f"{SUITE}: no {ENV} {method} cell with arch = \"metric\"")


def add_seed(text: str, method: str, seed: int) -> str:
    """``text`` (the suite) with ``seed`` in the taxi's ``method`` GNN cell (the block whose set has arch = "metric")."""
    cell = re.compile(r'(\[\[cells\]\]\nenv = "astoria-taxi"\nmethod = "' + method + r'"\nseeds = \[)([0-9, ]*)'
                      r'(\]\nsteps = [0-9_]+\nset = \{ arch = "metric")')
    m = cell.search(text)
    if m is None:
        raise SystemExit(f"{SUITE}: no {ENV} {method} cell (seeds, steps, then set = {{ arch = \"metric\", ...}})")
    seeds = sorted({int(s) for s in m.group(2).split(",") if s.strip()} | {seed})
    return text[:m.start()] + m.group(1) + ", ".join(map(str, seeds)) + m.group(3) + text[m.end():]


def pin_seeds(text: str, method: str, seeds: list[int]) -> str:
    """``text`` (test_reproduce.py) with the taxi ``method`` row of the paper suite pinned to ``seeds``."""
    row = re.compile(r'(\("", "astoria-taxi", "' + method + r'"\): \[)([0-9, ]*)(\])')
    if len(row.findall(text)) != 1:
        raise SystemExit(f"{TEST}: expected one pinned row (\"\", \"astoria-taxi\", \"{method}\")")
    return row.sub(lambda m: m.group(1) + ", ".join(map(str, seeds)) + m.group(3), text)


def main() -> None:
    method, seed = sys.argv[1], int(sys.argv[2])
    if method not in ("sv", "se", "sl"):
        raise SystemExit(f"finish_cell.py commits sv, se or sl cells, not {method!r}")
    dest = RESULTS / ENV / f"{method}-s{seed}"
    src = Path(sys.argv[3]) if len(sys.argv) > 3 else dest
    meta, config = (json.loads((src / f).read_text()) for f in ("meta.json", "config.json"))
    if not meta.get("finished"):
        raise SystemExit(f"{src}: the run did not finish (meta.json has no finished: true)")
    cell = gnn_cell(method)
    agent = config["agent_config"]
    wrong = {k: (agent.get(k), v) for k, v in cell.overrides.items() if agent.get(k) != v}
    if wrong or config["steps"] != cell.steps or config["seed"] != seed:
        raise SystemExit(f"{src}: not the suite's {method} GNN cell for seed {seed} (run, suite): {wrong}, "
                         f"steps {config['steps']} / {cell.steps}, seed {config['seed']}")
    for p in cell.placements:  # its own row and its variants (se_visited), each with its trace
        if not (src / f"eval_{p}.json").is_file() or not (src / f"trace_{p}.jsonl.gz").is_file():
            raise SystemExit(f"{src}: no eval_{p}.json or trace_{p}.jsonl.gz: evaluate the run "
                             f"(precondrl eval RUN{'' if p == method else ' --placement ' + p}) and gzip its trace")
    if src.resolve() != dest.resolve():
        shutil.copytree(src, dest, dirs_exist_ok=True)
    SUITE.write_text(add_seed(SUITE.read_text(), method, seed))
    suite = rebuild()
    seeds = seeds_by_method(suite, ENV)
    TEST.write_text(pin_seeds(TEST.read_text(), method, seeds[method]))
    for p in cell.placements:
        ev = json.loads((dest / f"eval_{p}.json").read_text())
        figures = ", ".join(f"{k} {ev[k]:.4f}" for k in ("success_rate", "dijkstra_match", "path_ratio", "spl"))
        print(f"{p} seed {seed}: {figures}")
    print("wall_s:", [json.loads(line).get("time/wall_s") for line in (dest / "metrics.jsonl").read_text().splitlines()][-1])
    print("now edit the numbers in benchmarks/README.md (the astoria-taxi table block from table.txt, its bullets, the "
          "audit line), README.md (audit line), docs/experiments.md; then `precondrl report` and its screenshot")


if __name__ == "__main__":
    main()
