"""``precondrl reproduce``: suites as data, cell states, resume and skip, commands equal to the shell scripts'.

The suite files are read as they are committed (``benchmarks/suites``); the paper suite is never run: its cells'
commands are checked against what ``benchmarks/*.sh`` run (with a stand-in for Python that records its argv)
and against the committed run configs.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from precondrl.cli import _overrides, build_parser, main
from precondrl.core.errors import PrecondError
from precondrl.experiments import reproduce as rp
from precondrl.experiments.apparatus import get_apparatus
from precondrl.experiments.registry import DOMAINS
from precondrl.experiments.reproduce import Cell, SuiteError

ROOT = Path(__file__).resolve().parents[2]
MG = "minigrid-om-1dlh"
TINY_PPO = {"n_envs": 4, "n_steps": 64, "epochs": 1, "minibatches": 2, "hidden": 16, "rnd_hidden": 16, "rnd_out": 16,
            "checkpoint_every": 1}


def _suite(*cells: dict[str, Any], **top: Any) -> dict[str, Any]:
    return {"name": "t", **top, "cells": list(cells)}


def _cell(**kw: Any) -> dict[str, Any]:
    return {"env": MG, "method": "se", **({} if "seeds" in kw else {"seed": 0}), "steps": 512, **kw}


# ---------------------------------------------------------------------------------------------- parsing
@pytest.mark.parametrize(("entry", "named", "fix"), [
    (_cell(env="minigird-om-1dlh"), "'minigird-om-1dlh'", "use one of minigrid-om-1dlh"),
    (_cell(method="ppo"), "'ppo'", "use one of baseline, se, sl, maskable_ppo"),
    (_cell(method="sv"), "'sv'", 'verifiers = ["sv"]'),
    (_cell(env="astoria-taxi", method="baseline"), "'baseline'", "use one of sv, se, sl"),
    ({"env": MG, "method": "se", "seed": 0}, "'steps'", "add steps = N"),
    ({"method": "se", "seed": 0, "steps": 1}, "'env'", 'add env = "minigrid-om-1dlh"'),
    ({"env": MG, "method": "se", "steps": 1}, "seed", "give exactly one of seed = N or seeds"),
    (_cell(stepz=3), "'stepz'", "the keys are"),
    (_cell(steps=0), "steps", "whole number >= 1, got 0"),
    (_cell(steps="1M"), "steps", "got '1M'"),
    ({**_cell(), "seeds": [0, 1]}, "seed", "exactly one of"),
    (_cell(method="baseline", verifiers=["sv_blok"]), "'sv_blok'", "use sv, sv_block"),
    (_cell(verifiers=["sv"]), "['sv']", "on a baseline's weights only"),
    (_cell(env="astoria-taxi", variants=["sv_visited"]), "['sv_visited']", "use se_visited"),
    (_cell(variants=["se_visited"]), "['se_visited']", "use none"),
    (_cell(env="astoria-taxi", variants="se_visited"), "'se_visited'", 'variants = ["se_visited"]'),
    (_cell(set={"seed": 3}), "seed", "use the cell's seed"),
    (_cell(set=[1]), "set", "must be a table"),
    (_cell(num_cpus=0), "num_cpus", "positive number"),
    (_cell(group="a/b"), "'a/b'", "folder name"),
    (_cell(eval_env_set=[1]), "eval_env_set", "must be a table"),
])
def test_a_bad_cell_raises_a_suite_error_naming_the_value_and_the_fix(entry: dict[str, Any], named: str,
                                                                     fix: str) -> None:
    with pytest.raises(SuiteError) as err:
        rp.parse_suite(_suite(entry), "bad.toml")
    msg = str(err.value)
    assert named in msg and fix in msg and "bad.toml, cell 1" in msg
    assert isinstance(err.value, PrecondError) and isinstance(err.value, ValueError)


@pytest.mark.parametrize(("data", "named"), [
    ({"cells": [_cell()]}, "missing 'name'"),
    ({"name": "t"}, "no [[cells]]"),
    ({"name": "t", "cell": [_cell()]}, "unknown key(s) 'cell'"),
    (_suite(_cell(), _cell()), "minigrid-om-1dlh/se-s0 listed twice"),
    (_suite(_cell(), defaults={"mg": {}}), "unknown env 'mg'"),
    (_suite(_cell(), defaults={MG: {"seed": 1}}), "unknown key(s) 'seed'"),
])
def test_a_bad_suite_raises_a_suite_error(data: dict[str, Any], named: str) -> None:
    with pytest.raises(SuiteError, match=None) as err:
        rp.parse_suite(data, "bad.toml")
    assert named in str(err.value)


def test_unknown_suites_and_bad_toml_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(SuiteError, match="unknown suite 'quik'.*quick, paper"):
        rp.load_suite("quik")
    with pytest.raises(SuiteError, match="does not exist"):
        rp.load_suite(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[[cells]\n")
    with pytest.raises(SuiteError, match="not valid TOML"):
        rp.load_suite(bad)


def test_defaults_merge_under_each_cell_and_seeds_expand() -> None:
    s = rp.parse_suite(_suite(_cell(seeds=[0, 2], set={"lr": 0.1}), defaults={MG: {"set": {"lr": 1, "hidden": 8},
                                                                                      "episodes": 7}}))
    assert [c.seed for c in s.cells] == [0, 2]
    assert all(c.overrides == {"lr": 0.1, "hidden": 8} and c.episodes == 7 for c in s.cells)


def test_eval_env_set_goes_to_every_evaluation_of_the_cell_and_is_checked_before_anything_runs() -> None:
    fetch = "fetch-pick-place"
    s = rp.parse_suite(_suite({"env": fetch, "method": "baseline", "seed": 0, "steps": 10, "verifiers": ["sv"],
                               "eval_env_set": {"window": 15}}, defaults={fetch: {"eval_env_set": {"tau_reach": 0.03}}}))
    cell = s.cells[0]
    assert cell.eval_options == {"tau_reach": 0.03, "window": 15} and cell.env_options == {}
    assert "--env-set" not in rp.train_command(cell, "r")  # the baseline trains under the defaults
    assert [argv[5:] for argv in rp.eval_commands(cell, "r")] == [
        ["--env-set", "tau_reach=0.03", "window=15"], ["--placement", "sv", "--env-set", "tau_reach=0.03", "window=15"]]
    rp._check_cells(s.cells)
    bad = rp.parse_suite(_suite({"env": fetch, "method": "baseline", "seed": 0, "steps": 10,
                                 "eval_env_set": {"tau_rech": 0.03}}))
    with pytest.raises(SuiteError, match="tau_rech.*eval_env_set"):
        rp._check_cells(bad.cells)


def test_seeds_option_runs_seeds_0_to_n_minus_1_of_every_row() -> None:
    s = rp.parse_suite(_suite(_cell(seed=0, set={"lr": 1}), _cell(seed=1, set={"lr": 2}),
                              _cell(method="sl", seeds=[0, 1, 2])))
    three = rp.select_cells(s, seeds=3)
    se = {c.seed: c.overrides["lr"] for c in three if c.method == "se"}
    assert se == {0: 1, 1: 2, 2: 2}  # a seed the suite does not list repeats the row's last entry
    assert sorted(c.key for c in rp.select_cells(s, seeds=1)) == [f"{MG}/se-s0", f"{MG}/sl-s0"]
    with pytest.raises(SuiteError, match="--seeds 0"):
        rp.select_cells(s, seeds=0)
    with pytest.raises(SuiteError, match="no cell of astoria-taxi"):
        rp.select_cells(s, env="astoria-taxi")


def test_the_quick_suite_covers_every_domain_and_placement_and_says_it_is_quick() -> None:
    s = rp.load_suite("quick")
    assert s.banner is not None and s.banner.startswith("quick suite") and "not the paper" in s.banner
    for env in DOMAINS:
        agent = rp.AGENTS[env]
        cells = [c for c in s.cells if c.env == env]
        assert {c.method for c in cells} == set(rp.TRAINED[agent]), env
        assert {p for c in cells for p in c.placements} == set(rp.TRAINED[agent]) | set(rp.VERIFIERS[agent]), env
    assert all(c.est_s is not None for c in s.cells)
    assert sum(c.est_s or 0 for c in s.cells) / 2 <= 30 * 60  # its own estimate, on 2 cores


def test_the_paper_suite_parses_with_every_committed_row() -> None:
    s = rp.load_suite("paper")
    rows: dict[tuple[str, str, str], list[int]] = {}
    for c in s.cells:
        rows.setdefault(c.row, []).append(c.seed)
    assert rows == {("", MG, "baseline"): [0, 1, 2], ("", MG, "se"): [0, 1, 2], ("", MG, "sl"): [0, 1, 2],
                    ("", MG, "maskable_ppo"): [0, 1, 2], ("", "fetch-pick-place", "baseline"): [0, 1, 2],
                    ("", "fetch-pick-place", "se"): [0, 1, 2], ("", "fetch-pick-place", "sl"): [0, 1, 2],
                    ("", "fetch-pick-place", "se_targets"): [0, 1, 2],
                    ("", "fetch-pick-place", "sl_targets"): [0, 1, 2],
                    ("", "astoria-taxi", "sv"): [0, 1, 2], ("", "astoria-taxi", "se"): [0, 1, 2], ("", "astoria-taxi", "sl"): [0, 1],
                    ("", "astoria-taxi", "sv_vin"): [0, 1, 2], ("", "astoria-taxi", "se_vin"): [0, 1, 2],
                    ("", "astoria-taxi", "sl_vin"): [0, 1, 2]}
    assert s.results == "benchmarks/results" and s.banner is None


# ---------------------------------------------------------------------------------------------- paper commands
FAKE_PY = """#!{python}
import json, os, sys
from pathlib import Path
argv = sys.argv[1:]
with open(os.environ["FAKE_LOG"], "a") as fh:
    fh.write(json.dumps(argv) + "\\n")
if argv[2] == "train":
    out = Path(argv[argv.index("--out") + 1])
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps({{"placement": argv[argv.index("--placement") + 1]}}))
    (out / "meta.json").write_text('{{"finished": true}}')
    (out / "agent").mkdir(exist_ok=True)  # the taxi trainer's metrics (cells.sh copies them)
    (out / "agent" / "metrics.jsonl").write_text("")
else:
    run = Path(argv[3])
    p = argv[argv.index("--placement") + 1] if "--placement" in argv else json.loads((run / "config.json").read_text())["placement"]
    (run / f"eval_{{p}}.json").write_text("{{}}")
"""


def _script_commands(tmp_path: Path, script: str, args: list[str], env: dict[str, str]) -> list[list[str]]:
    """What ``benchmarks/SCRIPT`` runs (copied into ``tmp_path``: the scripts write where they live)."""
    tree = tmp_path / "tree"
    (tree / "benchmarks").mkdir(parents=True, exist_ok=True)
    for name in ("cells.sh", "minigrid_om.sh", "fetch_variant.sh", "fetch_capture.sh", "astoria_taxi.sh",
                 "astoria_taxi_1m.sh", "astoria_taxi_gnn.sh"):
        shutil.copy(ROOT / "benchmarks" / name, tree / "benchmarks" / name)
    fake, log = tmp_path / "fake_python", tmp_path / "argv.jsonl"
    fake.write_text(FAKE_PY.format(python=sys.executable))
    fake.chmod(0o755)
    log.unlink(missing_ok=True)
    res = subprocess.run(["bash", str(tree / "benchmarks" / script), *args], capture_output=True, text=True, timeout=60,
                         env={"PATH": os.environ["PATH"], "PY": str(fake), "FAKE_LOG": str(log), **env})
    assert res.returncode == 0, res.stderr
    return [json.loads(line) for line in log.read_text().splitlines()]


def _parsed(argv: list[str]) -> dict[str, Any]:
    """A precondrl command line as the CLI reads it (the run folder by its name only)."""
    a = build_parser().parse_args(argv)
    if a.cmd == "train":
        return {"cmd": "train", "env": a.env, "placement": a.placement, "seed": a.seed, "steps": a.steps,
                "run": Path(a.out).name, "resume": a.resume, "no_progress": a.no_progress,
                "set": {**(get_apparatus(a.env, a.apparatus).overrides() if a.apparatus else {}), **_overrides(a.set)},
                "env_set": _overrides(a.env_set)}
    return {"cmd": "eval", "run": Path(a.run_dir).name, "episodes": a.episodes, "placement": a.placement,
            "env_set": _overrides(a.env_set)}


def _suite_commands(keys: list[str]) -> list[dict[str, Any]]:
    by_key = {c.key: c for c in rp.load_suite("paper").cells}
    out = []
    for key in keys:
        cell = by_key[key]
        out.append(_parsed(rp.train_command(cell, f"runs/{cell.name}")[3:]))
        out += [_parsed(argv[3:]) for argv in rp.eval_commands(cell, f"runs/{cell.name}")]
    return out


@pytest.mark.parametrize(("script", "args", "env", "keys"), [
    ("minigrid_om.sh", ["se:0:500000", "sl:2:1000000"], {}, [f"{MG}/se-s0", f"{MG}/sl-s2"]),
    ("minigrid_om.sh", ["baseline:2:10000000"], {"TRAIN_ARGS": "--set async_rollout=true --set checkpoint_every=100"},
     [f"{MG}/baseline-s2"]),
    ("fetch_variant.sh", ["deep-utd2-ln-ebp-rank", "se_targets:1:60000", "sl_targets:0:60000"],
     {"EXTRA_SET": "checkpoint_every=10000"}, ["fetch-pick-place/se_targets-s1", "fetch-pick-place/sl_targets-s0"]),
    ("fetch_capture.sh", ["se:0:150000", "sl:0:150000", "baseline:1:300000"], {},
     ["fetch-pick-place/se-s0", "fetch-pick-place/sl-s0", "fetch-pick-place/baseline-s1"]),
    ("astoria_taxi.sh", ["sl:1:50000", "sv:2:50000"], {}, ["astoria-taxi/sl_vin-s1", "astoria-taxi/sv_vin-s2"]),
    ("astoria_taxi_gnn.sh", ["se:0:1000000", "sv:0:1000000"], {}, ["astoria-taxi/se-s0", "astoria-taxi/sv-s0"]),
])
def test_paper_cells_run_the_shell_scripts_commands(tmp_path: Path, script: str, args: list[str], env: dict[str, str],
                                                    keys: list[str]) -> None:
    ran = [_parsed(argv[2:]) for argv in _script_commands(tmp_path, script, args, env)]
    assert ran == _suite_commands(keys)


def test_paper_cells_equal_the_committed_runs_configs() -> None:
    found: dict[tuple[str, str, int, int], list[dict[str, Any]]] = {}
    for path in (ROOT / "benchmarks").rglob("config.json"):
        c = json.loads(path.read_text())
        if {"env_id", "placement", "seed", "steps", "agent_config"} <= set(c):
            found.setdefault((c["env_id"], c["placement"], c["seed"], c["steps"]), []).append(c)
    if not found:
        pytest.skip("no committed run configs under benchmarks/")
    for cell in rp.load_suite("paper").cells:
        configs = found.get((cell.env, cell.method, cell.seed, cell.steps), [])
        assert any(not rp._mismatch(cell, c) and all(rp._same(c["agent_config"].get(k), v)
                                                     for k, v in cell.overrides.items()) for c in configs), cell.key


# ---------------------------------------------------------------------------------------------- cell states
def _eval(env: str, placement: str, seed: int, success: float) -> dict[str, Any]:
    return {"env_id": env, "placement": placement, "run_placement": placement, "seed": seed, "success_rate": success,
            "env_steps": 512, "norm_return": 0.5, "episodes": 4, "trace_counts": {"illegal": 0}, "wall_s": 1.0}


def _fake_cell(folder: Path, cell: Cell, finished: bool = True, evals: bool = True) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    config = {"env_id": cell.env, "placement": cell.method, "seed": cell.seed, "steps": cell.steps,
              "agent_config": dict(cell.overrides)}
    (folder / "config.json").write_text(json.dumps(config))
    (folder / "meta.json").write_text(json.dumps({"sessions": [], "finished": finished}))
    for p in cell.placements if evals else ():
        (folder / f"eval_{p}.json").write_text(json.dumps(_eval(cell.env, p, cell.seed, 0.75 + 0.25 * cell.seed)))


def test_cell_states_from_the_files(tmp_path: Path) -> None:
    cell = Cell(MG, "baseline", 0, 512, {"lr": 0.1, "checkpoint_every": 3}, verifiers=("sv",))
    run, dest = tmp_path / "run", tmp_path / "res"
    assert rp.cell_state(cell, run, dest) == "train"
    _fake_cell(run, cell, finished=False, evals=False)
    assert rp.cell_state(cell, run, dest) == "resume"
    _fake_cell(run, cell, evals=False)
    assert rp.cell_state(cell, run, dest) == "evaluate"
    (run / "eval_baseline.json").write_text(json.dumps(_eval(MG, "baseline", 0, 1.0)))
    (run / "eval_sv.json").write_text('{"success_rate": 0.')  # cut short by a kill: evaluated again
    assert rp.cell_state(cell, run, dest) == "evaluate"
    _fake_cell(run, cell)
    assert rp.cell_state(cell, run, dest) == "copy"
    rp.copy_results(run, dest)
    assert rp.cell_state(cell, run, dest) == "done"
    assert rp.cell_progress(cell, run, dest) == (1.0, "done")
    other = Cell(MG, "baseline", 0, 1024, {"lr": 0.2, "checkpoint_every": 9}, verifiers=("sv",))  # a resume key may differ
    with pytest.raises(SuiteError, match=r"holds another cell.*steps=512 \(the suite: 1024\).*set lr=0.1 \(the suite: 0.2\)"):
        rp.cell_state(other, run, dest)


def test_progress_reads_the_metrics_and_commands_resume(tmp_path: Path) -> None:
    cell = Cell(MG, "se", 0, 1000, {"checkpoint_every": 5, "lr": 0.1})
    run = tmp_path / "run"
    _fake_cell(run, cell, finished=False, evals=False)
    (run / "metrics.jsonl").write_text('{"global_step": 250}\n{"global_step": 500}\n{"global_st')
    frac, status = rp.cell_progress(cell, run, tmp_path / "res")
    assert frac == pytest.approx(rp.TRAIN_SHARE / 2) and status == "training 500/1k"
    argv = rp.train_command(cell, run, resume=True)
    assert argv[-4:] == ["--resume", "--no-progress", "--set", "checkpoint_every=5"]  # lr would change the run


def test_finished_cells_are_skipped_and_tables_carry_the_banner(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    suite = rp.parse_suite(_suite(_cell(method="baseline", seeds=[0, 1], verifiers=["sv"]),
                                  banner="quick suite: small budgets, not the paper's numbers",
                                  runs=str(tmp_path / "runs"), results=str(tmp_path / "res")))
    for c in suite.cells:
        _fake_cell(tmp_path / "res" / c.key, c)
    monkeypatch.setattr(rp, "_call", lambda *a: pytest.fail("a finished cell ran a step"))
    out = io.StringIO()
    summary = rp.reproduce(suite, report=False, stream=out)
    assert [o.status for o in summary.outcomes] == ["skipped", "skipped"] and summary.exit_code == 0
    table = (tmp_path / "res" / MG / "table.txt").read_text()
    assert table.startswith("quick suite: small budgets, not the paper's numbers\n") and "SV: PPO + RND" in table
    rows = json.loads((tmp_path / "res" / MG / "table.json").read_text())
    assert {r["suite"] for r in rows} == {"t"} and {r["method"] for r in rows} == {"baseline", "sv"}
    assert "2 cells (2 already done)" in out.getvalue() and "\x1b[" not in out.getvalue()
    manifest = json.loads((tmp_path / "runs" / "reproduce-t.json").read_text())
    assert [c["planned"] for c in manifest["cells"]] == ["done", "done"]


@pytest.mark.expensive
def test_an_interrupted_cell_resumes_from_its_checkpoint(tmp_path: Path) -> None:
    from precondrl.experiments.runs import train

    run = tmp_path / "runs" / MG / "se-s0"
    train(MG, "se", 512, 0, run, progress=False, agent_overrides=TINY_PPO)
    assert (run / "checkpoint.pt").exists()
    config = json.loads((run / "config.json").read_text())  # as if it had been started for 1024 steps and killed
    config["steps"] = config["agent_config"]["total_steps"] = 1024
    (run / "config.json").write_text(json.dumps(config))
    meta = json.loads((run / "meta.json").read_text())
    meta["finished"] = False
    (run / "meta.json").write_text(json.dumps(meta))
    suite = rp.parse_suite(_suite(_cell(steps=1024, set=TINY_PPO, episodes=3), runs=str(tmp_path / "runs"),
                                  results=str(tmp_path / "res")))
    assert [j.state for j in rp.plan(suite.cells, tmp_path / "runs", tmp_path / "res")] == ["resume"]
    out = io.StringIO()
    summary = rp.reproduce(suite, report=False, stream=out, jobs=1)
    assert summary.exit_code == 0, out.getvalue()
    sessions = json.loads((run / "meta.json").read_text())["sessions"]
    assert [s["resume"] for s in sessions] == [False, True] and sessions[-1].get("restarted") is None
    steps = [json.loads(line)["global_step"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(set(steps)) and steps[-1] == 1024  # continued from 512, no row twice
    dest = tmp_path / "res" / MG / "se-s0"
    assert {p.name for p in dest.iterdir()} == {"config.json", "meta.json", "metrics.jsonl", "eval_se.json",
                                                "trace_se.jsonl.gz"}
    assert json.loads((dest / "eval_se.json").read_text())["episodes"] == 3
    assert "--resume" in (run / rp.LOG_NAME).read_text()
    assert "minigrid-om-1dlh/se-s0: resume" in out.getvalue() and "minigrid-om-1dlh/se-s0: done" in out.getvalue()


# ---------------------------------------------------------------------------------------------- display
class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_falls_back_to_plain_lines_without_a_tty() -> None:
    stream = io.StringIO()
    plain = rp.make_display(stream, interval_s=0)
    assert isinstance(plain, rp.PlainDisplay)
    snap = rp.Snapshot({f"{MG}/se-s0": (0.5, "training 256/512"), f"{MG}/sl-s0": (0.0, "queued")}, 0.25, 90.0, 0, 0, 2)
    plain.event("minigrid-om-1dlh/se-s0: train")
    plain.update(snap)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and all(line.startswith("[") and line[9] == "]" for line in lines)
    assert "overall 25 % (0/2 cells done), ETA 0:01:30; minigrid-om-1dlh/se-s0 training 256/512" in lines[1]
    rich = rp.make_display(_Tty())
    assert isinstance(rich, rp.RichDisplay)
    rich.update(snap)
    rich.close()


def test_cli_dry_run_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    suite = tmp_path / "s.toml"
    suite.write_text(f'name = "s"\nruns = "{tmp_path}/runs"\nresults = "{tmp_path}/res"\n'
                     f'[[cells]]\nenv = "{MG}"\nmethod = "baseline"\nseed = 0\nsteps = 512\nverifiers = ["sv"]\n')
    assert main(["reproduce", "--suite", str(suite), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "minigrid-om-1dlh/baseline-s0: train" in out and "--placement sv" in out
    assert main(["reproduce", "--suite", "nope"]) == 2
    assert "unknown suite 'nope'" in capsys.readouterr().err
    assert main(["reproduce", "--suite", str(suite), "--address", "ray://x:1"]) == 2
    assert "add --backend ray" in capsys.readouterr().err
    other = Cell(MG, "baseline", 0, 1024, verifiers=("sv",))  # a result folder from another budget
    _fake_cell(tmp_path / "res" / other.key, other)
    assert main(["reproduce", "--suite", str(suite), "--dry-run"]) == 0
    assert "baseline-s0: conflict (" in capsys.readouterr().out
    with pytest.raises(SuiteError, match="steps=1024 \\(the suite: 512\\)"):
        rp.reproduce(str(suite), report=False, stream=io.StringIO())
    shutil.rmtree(tmp_path / "res")
    bad = tmp_path / "bad.toml"
    bad.write_text(suite.read_text().replace("steps = 512", "steps = 512\nset = { lrr = 1 }"))
    assert main(["reproduce", "--suite", str(bad)]) == 2
    assert "cell minigrid-om-1dlh/baseline-s0: bad --set override" in capsys.readouterr().err


def test_the_local_backend_runs_cells_within_its_cpus(monkeypatch: pytest.MonkeyPatch) -> None:
    from precondrl.experiments import backends

    release = threading.Event()

    def fake_run(job: rp.CellJob) -> rp.CellOutcome:
        release.wait(10)
        return rp.CellOutcome(job.cell.key, "done")

    monkeypatch.setattr(backends, "run_cell", fake_run)
    with backends.make_backend("local", jobs=2) as b:
        assert isinstance(b, backends.LocalBackend)
        b.submit(rp.CellJob(Cell(MG, "se", 0, 1, num_cpus=2), "r", "d"))
        assert not b.can_start(1) and b.busy() and b.wait(0.05) == []
        release.set()
        assert [o.key for o in b.wait(10)] == [f"{MG}/se-s0"] and not b.busy()
        assert b.can_start(4)  # larger than --jobs: it runs alone
    with pytest.raises(PrecondError, match="unknown backend 'slurm'"):
        backends.make_backend("slurm")


def test_the_report_gets_the_suite_banner_under_its_title(tmp_path: Path) -> None:
    page, md = tmp_path / "index.html", tmp_path / "report.md"
    page.write_text("<body>\n<h1>precondrl: results report</h1>\n<p>Built by</p>\n")
    md.write_text("# precondrl: results report\n\nBuilt by\n")
    rp._banner_report(page, md, "quick suite: small budgets, not the paper's numbers")
    assert ("<h1>precondrl: results report</h1>\n<p class=\"suite-banner\"><strong>quick suite: small budgets, not the "
            "paper&#x27;s numbers</strong></p>\n<p>Built by</p>") in page.read_text()
    assert md.read_text().startswith("# precondrl: results report\n\n**quick suite: small budgets, not the paper's numbers**"
                                     "\n\nBuilt by")


def test_a_failing_cell_is_reported_and_the_others_go_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    suite = rp.parse_suite(_suite(_cell(), _cell(method="sl"), runs=str(tmp_path / "runs"), results=str(tmp_path / "res")))
    cells = {c.method: c for c in suite.cells}

    def fake_call(argv: list[str], log: Path, env: dict[str, str] | None = None) -> float:
        assert env is not None and env["OMP_NUM_THREADS"] == os.environ.get("OMP_NUM_THREADS", "1")
        if argv[3] == "train":
            cell = cells[argv[argv.index("--placement") + 1]]
            if cell.method == "sl":
                raise rp.CellFailed("`train` exited with 1", 2.5)
            _fake_cell(Path(argv[argv.index("--out") + 1]), cell, evals=False)
        else:
            (Path(argv[4]) / "eval_se.json").write_text(json.dumps(_eval(MG, "se", 0, 1.0)))
        return 1.0

    monkeypatch.setattr(rp, "_call", fake_call)
    monkeypatch.setattr(rp, "_check_cells", lambda cells: None)
    out = io.StringIO()
    summary = rp.reproduce(suite, report=False, stream=out, jobs=2, poll_s=0.05)
    status = {o.key: (o.status, o.cpu_s) for o in summary.outcomes}
    assert status == {f"{MG}/se-s0": ("done", 2.0), f"{MG}/sl-s0": ("failed", 2.5)} and summary.exit_code == 1
    assert "minigrid-om-1dlh/sl-s0: failed in" in out.getvalue() and "1 done, 0 skipped, 1 failed" in out.getvalue()
    assert (tmp_path / "res" / MG / "se-s0" / "eval_se.json").exists()
    assert rp.cell_state(cells["sl"], tmp_path / "runs" / MG / "sl-s0", tmp_path / "res" / MG / "sl-s0") == "train"
