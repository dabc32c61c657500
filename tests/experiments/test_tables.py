import json
from pathlib import Path

import pytest

from precondrl.cli import main
from precondrl.experiments.registry import DOMAINS
from precondrl.experiments.tables import collect_curves, eval_method, speedups

ENV = "fetch-pick-place"
RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results"


def _run(root, name, placement, seed, curve, sv_curve=None, success=0.9):
    d = root / ENV / name
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"env_id": ENV, "placement": placement, "seed": seed}))
    rows = []
    for i, v in enumerate(curve):
        row = {"global_step": (i + 1) * 10_000, "success_eval": v}
        if sv_curve:
            row["success_eval_sv"] = sv_curve[i]
        rows.append(json.dumps(row))
    (d / "metrics.jsonl").write_text("\n".join(rows))
    res = {"env_id": ENV, "placement": placement, "seed": seed, "success_rate": success, "env_steps": 10_000 * len(curve),
           "norm_return": None, "episodes": 100, "trace_counts": {"illegal": 0}}
    (d / f"eval_{placement}.json").write_text(json.dumps(res))


def test_curves_speedup_and_fetch_table(tmp_path, capsys):
    for s in (0, 1):
        _run(tmp_path, f"baseline-s{s}", "baseline", s, [0.0, 0.2, 0.5, 0.8, 1.0], [0.0, 0.3, 0.6, 0.8, 1.0])
        _run(tmp_path, f"se-s{s}", "se", s, [0.1, 0.9, 1.0, 1.0, 1.0])
    curves = collect_curves(ENV, tmp_path)
    assert set(curves) == {"baseline", "sv", "se"} and curves["se"]["n_seeds"] == 2
    sp = speedups(curves)
    assert sp["baseline"]["steps_to_80pct"] == 40_000 and sp["se"]["steps_to_80pct"] == 20_000
    assert sp["se"]["speedup"] == 2.0 and sp["sv"]["speedup"] == 1.0
    assert sp["se"]["steps_to_level"] == 20_000 and sp["se"]["speedup_level"] == 2.0  # baseline at 80 % by 40k
    assert not sp["se"]["speedup_level_bound"]
    assert main(["table", ENV, "--json", "--results", str(tmp_path)]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["se"]["speedup"] == 2.0 and rows["se"]["steps_to_80pct"] == 20_000 and rows["se"]["n_seeds"] == 2
    assert main(["plot", ENV, "--results", str(tmp_path), "--out", str(tmp_path / "c.png")]) == 0
    assert (tmp_path / "c.png").stat().st_size > 1000


def test_speedups_per_seed_pair_each_seed_with_the_baselines_same_seed(tmp_path, capsys):
    _run(tmp_path, "baseline-s0", "baseline", 0, [0.0, 0.2, 0.5, 0.8, 1.0])
    _run(tmp_path, "baseline-s1", "baseline", 1, [0.0, 0.0, 0.8, 1.0, 1.0])
    _run(tmp_path, "se-s0", "se", 0, [0.1, 0.9, 1.0, 1.0, 1.0])
    _run(tmp_path, "se-s1", "se", 1, [0.0, 0.0, 0.0, 0.0, 0.3])  # never at the threshold
    _run(tmp_path, "se-s2", "se", 2, [0.9, 1.0, 1.0, 1.0, 1.0])  # no baseline of seed 2
    sp = speedups(collect_curves(ENV, tmp_path))
    assert sp["se"]["threshold"] == 0.8  # 80 % of the baseline's mean final success (1.0)
    assert sp["se"]["speedup_runs"] == [{"seed": 0, "steps_to_80pct": 20_000, "speedup": 2.0},
                                        {"seed": 1, "steps_to_80pct": None, "speedup": None},
                                        {"seed": 2, "steps_to_80pct": 10_000, "speedup": None}]
    assert [r["speedup"] for r in sp["baseline"]["speedup_runs"]] == [1.0, 1.0]
    assert main(["table", ENV, "--results", str(tmp_path)]) == 0
    assert "SE: s0 2.00, s1 -, s2 -." in capsys.readouterr().out


def test_plot_without_results_is_an_error(tmp_path, capsys):
    assert main(["plot", ENV, "--results", str(tmp_path)]) == 2
    assert "no learning curves" in capsys.readouterr().err


def test_a_baseline_that_never_learns_gives_a_speedup_lower_bound(tmp_path, capsys):
    _run(tmp_path, "baseline-s0", "baseline", 0, [0.04, 0.03, 0.05, 0.04, 0.04], success=0.04)
    _run(tmp_path, "se-s0", "se", 0, [0.1, 0.5, 0.85, 0.9, 1.0])
    sp = speedups(collect_curves(ENV, tmp_path))
    # 80 % of a 4 % baseline is reached at the first evaluation by everyone: the 4.1 ratio says nothing
    assert sp["se"]["speedup"] == 1.0
    # at 80 % absolute success: the baseline never gets there in its 50k, SE by 30k -> at least 50/30
    assert sp["se"]["steps_to_level"] == 30_000 and sp["se"]["speedup_level_bound"]
    assert abs(sp["se"]["speedup_level"] - 50 / 30) < 1e-9 and sp["baseline"]["speedup_level"] is None
    assert main(["table", ENV, "--results", str(tmp_path)]) == 0
    assert ">=1.67" in capsys.readouterr().out


def test_a_variant_row_names_its_paper_placement_but_not_the_papers_numbers(tmp_path, capsys):
    # issue 35: method names are exact, so the paper's SE is printed beside `se` only, never beside a
    # variant of it (before, it stood beside "SE + g* targets" when `se` had no result)
    _run(tmp_path, "baseline-s0", "baseline", 0, [0.2, 0.9])
    _run(tmp_path, "se_targets-s0", "se_targets", 0, [1.0, 1.0])
    assert main(["table", ENV, "--json", "--results", str(tmp_path)]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert rows["se_targets"]["placement"] == "se" and rows["baseline"]["placement"] == "baseline"
    assert rows["se_targets"]["setting"] == "variant" and rows["baseline"]["setting"] == "paper"
    assert main(["table", ENV, "--results", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    se_line = next(x for x in lines if x.startswith("SE + g* targets"))
    assert se_line.split("|")[1].split()[:2] == ["-", "-"]  # no paper numbers beside a variant
    se_paper = next(x for x in lines if x.startswith("SE: "))  # the paper's SE: "(no result yet)"
    assert "no result yet" in se_paper and se_paper.split("|")[1].split()[:2] == ["100k", "97.0"]
    assert any(x.startswith("SL: ") and "no result yet" in x for x in lines)
    # the paper's rows (with the ones we lack) under their heading, the variants under theirs
    paper_at, variant_at = lines.index("-- The paper's setups --"), lines.index("-- Variants (not the paper's setups) --")
    assert paper_at < lines.index(se_paper) < variant_at < lines.index(se_line)


def test_every_row_carries_its_iqm_and_bootstrap_interval_over_seeds(tmp_path, capsys):
    for s, succ in enumerate((0.5, 0.7, 0.9, 1.0)):
        _run(tmp_path, f"baseline-s{s}", "baseline", s, [0.2, succ], success=succ)
    _run(tmp_path, "se_targets-s0", "se_targets", 0, [1.0, 1.0], success=1.0)
    assert main(["table", ENV, "--json", "--results", str(tmp_path)]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    base = rows["baseline"]
    assert base["seeds"] == [0, 1, 2, 3] and base["success_runs"] == [0.5, 0.7, 0.9, 1.0]
    assert abs(base["iqm"] - 0.8) < 1e-12  # 4 runs: the trimmed mean drops the lowest and the highest
    assert 0.5 <= base["ci_low"] < base["iqm"] < base["ci_high"] <= 1.0 and base["ci_level"] == 0.95
    se = rows["se_targets"]
    assert se["iqm"] == se["ci_low"] == se["ci_high"] == 1.0 and se["n_seeds"] == 1
    assert main(["table", ENV, "--json", "--results", str(tmp_path)]) == 0
    assert {r["method"]: r for r in json.loads(capsys.readouterr().out)} == rows  # seeded: same files, same interval
    assert main(["table", ENV, "--results", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "IQM [95% CI]" in out and f"80.0 [{100 * base['ci_low']:.1f}, {100 * base['ci_high']:.1f}]" in out
    assert "100.0 [100.0, 100.0]" in next(x for x in out.splitlines() if x.startswith("SE + g* targets"))


def test_the_committed_results_hold_one_folder_per_cell_the_tables_read():
    """``benchmarks/results/<env>/<method>-s<seed>/``: one folder per domain, in it one per cell, each named
    after the (method, seed) that ``precondrl table ENV`` counts its own evaluation under (a taxi GoalVIN run of
    ``se`` is ``se_vin-sS``); beside the cells only the committed table and curves."""
    if not RESULTS.is_dir():
        pytest.skip("no committed results")
    assert sorted(p.name for p in RESULTS.iterdir()) == sorted(DOMAINS)
    for env in DOMAINS:
        entries = list((RESULTS / env).iterdir())
        assert {p.name for p in entries if p.is_file()} <= {"table.txt", "table.json", "curves.png"}, env
        cells = [p for p in entries if p.is_dir()]
        assert cells, env
        for cell in cells:
            method, sep, seed = cell.name.rpartition("-s")
            assert sep and seed.isdigit(), cell
            counted = set()
            for path in cell.glob("eval_*.json"):
                res = json.loads(path.read_text())
                assert res["env_id"] == env and int(res["seed"]) == int(seed), path
                counted.add(eval_method(env, res, path))
            assert method in counted, (cell, counted)


def test_namespaced_and_flat_metric_rows_give_the_same_curves(tmp_path):
    from precondrl.agents.runio import namespaced_row

    for s in (0, 1):
        _run(tmp_path / "flat", f"baseline-s{s}", "baseline", s, [0.0, 0.2, 0.5, 0.8, 1.0], [0.0, 0.3, 0.6, 0.8, 1.0])
        _run(tmp_path / "flat", f"se-s{s}", "se", s, [0.1, 0.9, 1.0, 1.0, 1.0])
    for n_new in (5, 2):  # every row namespaced; the last two only (a flat run resumed under this code)
        new = tmp_path / f"new{n_new}"
        (new / ENV).mkdir(parents=True)
        for run in (tmp_path / "flat" / ENV).iterdir():
            (new / ENV / run.name).mkdir()
            for f in run.iterdir():
                (new / ENV / run.name / f.name).write_text(f.read_text())
            rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
            rows = rows[:-n_new] + [namespaced_row(r) for r in rows[-n_new:]]
            assert "charts/success_eval" in rows[-1]
            (new / ENV / run.name / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows))
        assert collect_curves(ENV, new) == collect_curves(ENV, tmp_path / "flat")
