"""``precondrl reproduce`` names a cell's run directory and result folder after its table row, as the shell scripts do.

A taxi cell trained with ``arch = "vin"`` (GoalVIN) is the table's ``se_vin`` row, so its folders are
``astoria-taxi/se_vin-sSEED`` (``benchmarks/astoria_taxi.sh``'s), never ``se-sSEED``, where the paper's GNN cells
belong: one suite holds both.
"""

from __future__ import annotations

import io
import tomllib
from pathlib import Path

import pytest

from precondrl.experiments import reproduce as rp
from precondrl.experiments.reproduce import Cell

ROOT = Path(__file__).resolve().parents[2]
VIN = {"arch": "vin", "iterations": 80}


@pytest.mark.parametrize(("cell", "result_key"), [
    (Cell("astoria-taxi", "se", 1, 100, VIN), "astoria-taxi/se_vin-s1"),
    (Cell("astoria-taxi", "sl", 0, 100, {"arch": "mpnn"}), "astoria-taxi/sl-s0"),
    (Cell("astoria-taxi", "sv", 2, 100), "astoria-taxi/sv-s2"),
    (Cell("minigrid-om-1dlh", "baseline", 0, 100, {"arch": "vin"}, group="1m"), "1m/minigrid-om-1dlh/baseline-s0"),
    (Cell("fetch-pick-place", "se_targets", 0, 100), "fetch-pick-place/se_targets-s0"),
])
def test_the_result_folder_is_the_table_row(cell: Cell, result_key: str) -> None:
    assert cell.result_key == result_key
    assert cell.key == "/".join(p for p in (cell.group, cell.env, cell.name) if p)


def test_a_goalvin_and_a_gnn_cell_of_one_placement_and_seed_are_two_rows_with_their_own_folders(tmp_path: Path) -> None:
    vin, gnn = Cell("astoria-taxi", "se", 0, 100, VIN), Cell("astoria-taxi", "se", 0, 100, {"arch": "metric"})
    jobs = rp.plan([vin, gnn], tmp_path / "runs", tmp_path / "res")
    assert [Path(j.run) for j in jobs] == [(tmp_path / "runs" / "astoria-taxi" / n).resolve() for n in ("se_vin-s0", "se-s0")]
    assert [Path(j.dest) for j in jobs] == [(tmp_path / "res" / "astoria-taxi" / n).resolve() for n in ("se_vin-s0", "se-s0")]
    assert vin.row != gnn.row
    cell = '[[cells]]\nenv = "astoria-taxi"\nmethod = "se"\nseed = 0\nsteps = 100\nset = {{ arch = "{}" }}\n'
    suite = rp.parse_suite(tomllib.loads('name = "both"\n' + cell.format("vin") + cell.format("metric")))
    assert [c.key for c in suite.cells] == ["astoria-taxi/se_vin-s0", "astoria-taxi/se-s0"]


def test_every_committed_paper_cell_is_done(tmp_path: Path) -> None:
    results = ROOT / "benchmarks" / "results"
    if not (results / "astoria-taxi").is_dir():
        pytest.skip("no committed results under benchmarks/results")
    suite = rp.load_suite("paper")
    jobs = rp.plan(suite.cells, tmp_path / "runs", results)
    assert {j.cell.key: j.state for j in jobs} == {c.key: "done" for c in suite.cells}
    out = io.StringIO()
    rp.reproduce(suite, runs=tmp_path / "runs", dry_run=True, stream=out)
    assert out.getvalue().count(": done\n") == len(suite.cells)
