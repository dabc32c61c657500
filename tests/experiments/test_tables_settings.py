"""`precondrl table`: the paper's setups, then variants, then references; exact method names; Figure 3a's panels."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from precondrl.cli import main
from precondrl.experiments.tables import SETTING_HEADINGS, collect_curves, plot_curves, reference_levels, setting_of

FETCH = "fetch-pick-place"
TAXI = "astoria-taxi"
MG = "minigrid-om-1dlh"


def _eval(root: Path, env: str, run: str, placement: str, seed: int, success: float, *, config: dict[str, Any] | None = None,
          curve: list[float] | None = None, **extra: Any) -> Path:
    """A run folder as `precondrl train` + `eval` leave it (``config=None``: no config.json, like a reference)."""
    d = root / env / run
    d.mkdir(parents=True, exist_ok=True)
    if config is not None:
        (d / "config.json").write_text(json.dumps({"env_id": env, "placement": placement, "seed": seed, **config}))
    if curve is not None:
        (d / "metrics.jsonl").write_text("\n".join(json.dumps({"global_step": 10_000 * (i + 1), "success_eval": v})
                                                   for i, v in enumerate(curve)))
    res = {"env_id": env, "placement": placement, "seed": seed, "success_rate": success, "env_steps": 100_000,
           "norm_return": None, "episodes": 100, "trace_counts": {"illegal": 0}, **extra}
    path = d / f"eval_{placement}.json"
    path.write_text(json.dumps(res))
    return path


def _table(root: Path, env: str, capsys: pytest.CaptureFixture[str]) -> tuple[list[dict[str, Any]], list[str]]:
    assert main(["table", env, "--json", "--results", str(root)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert main(["table", env, "--results", str(root)]) == 0
    return rows, capsys.readouterr().out.splitlines()


def _section(lines: list[str], heading: str) -> list[str]:
    """The lines under ``-- heading --`` up to the next heading or the footnotes."""
    start = lines.index(f"-- {SETTING_HEADINGS[heading]} --") + 1
    end = next((i for i in range(start, len(lines)) if lines[i].startswith(("-- ", "IQM [95% CI]:"))), len(lines))
    return lines[start:end]


def test_fetch_rows_come_as_paper_variant_reference_with_the_2cm_success(tmp_path, capsys):
    cfg = {"agent": "sac_her"}
    for s in (0, 1):
        _eval(tmp_path, FETCH, f"baseline-s{s}", "baseline", s, 0.9, config=cfg, success_2cm=0.5 + 0.1 * s)
        _eval(tmp_path, FETCH, f"baseline-s{s}", "sv", s, 0.92, config=cfg, success_2cm=0.6)
        _eval(tmp_path, FETCH, f"se-s{s}", "se", s, 0.95, config=cfg, final_distance=[0.01, 0.015, 0.03, 0.001])
        _eval(tmp_path, FETCH, f"sl_targets-s{s}", "sl_targets", s, 0.97, config=cfg)  # no 2 cm recorded
        _eval(tmp_path, FETCH, f"se_targets-s{s}", "se_targets", s, 1.0, config=cfg, success_2cm=0.8)
        _eval(tmp_path, FETCH, f"p_controller_targets-s{s}", "p_controller_targets", s, 1.0, success_2cm=0.7,
              reference=True)
    rows, lines = _table(tmp_path, FETCH, capsys)
    assert [r["method"] for r in rows] == ["baseline", "sv", "se", "se_targets", "sl_targets", "p_controller_targets"]
    assert [r["setting"] for r in rows] == ["paper"] * 3 + ["variant"] * 2 + ["reference"]
    by = {r["method"]: r for r in rows}
    assert by["baseline"]["success_2cm"] == pytest.approx(0.55) and by["baseline"]["success_2cm_runs"] == [0.5, 0.6]
    assert by["se"]["success_2cm"] == 0.75  # 3 of the 4 final distances are under 0.02 m
    assert by["sl_targets"]["success_2cm"] is None  # not recorded: missing, not made up
    assert by["p_controller_targets"]["placement"] is None and by["se_targets"]["placement"] == "se"
    assert all("success_mean" in r and "success_2cm" in r for r in rows)
    paper, variants, refs = (_section(lines, k) for k in ("paper", "variant", "reference"))
    assert paper[0].startswith("SAC + HER (baseline)") and paper[1].startswith("SV: ") and paper[2].startswith("SE: ")
    assert paper[3].startswith("SL: ") and "no result yet" in paper[3]  # the paper's SL, which we lack, in its place
    assert [x.split(":")[0] for x in variants] == ["SE + g* targets", "SL + g* targets"]
    assert len(refs) == 1 and refs[0].startswith("P-controller on g* targets")
    head = lines[1]
    assert head.index("Success (%)") < head.index("2cm (%)") < head.index("IQM")
    col = slice(head.index("Success (%)") + len("Success (%)"), head.index("2cm (%)") + len("2cm (%)"))
    assert paper[0][col].split()[-1] == "55.0" and variants[1][col].split()[-1] == "-"
    assert "the paper's threshold" in lines[-1]


def test_taxi_runs_are_named_by_their_architecture_not_their_folder(tmp_path, capsys):
    vin, mpnn = {"agent_config": {"arch": "vin"}}, {"agent_config": {"arch": "mpnn"}}
    route = {"dijkstra_match": 0.9, "path_ratio": 1.0, "spl": 0.99}
    for s in (0, 1):
        _eval(tmp_path, TAXI, f"se-s{s}", "se", s, 1.0, config=vin, **route)  # a GoalVIN run in an "se" folder
        _eval(tmp_path, TAXI, f"gnn-{s}", "sv", s, 0.8, config=mpnn, **route)  # a GNN run in any folder
        for ref, m in (("greedy", 0.04), ("dijkstra", 1.0)):
            _eval(tmp_path, TAXI, f"se-s{s}", ref, s, 1.0, config=vin, **{**route, "dijkstra_match": m})
    _eval(tmp_path, TAXI, "sl-s0", "sl", 0, 0.7, config={}, **route)  # a config that names no arch: the GNN default
    _eval(tmp_path, TAXI, "vin_lengths-s0", "vin_lengths", 0, 1.0, **{**route, "dijkstra_match": 1.0})
    rows, lines = _table(tmp_path, TAXI, capsys)
    got = [(r["method"], r["setting"], r["policy"], r["placement"]) for r in rows]
    assert got == [("sv", "paper", "gnn", "sv"), ("sl", "paper", "gnn", "sl"), ("se_vin", "variant", "vin", "se"),
                   ("greedy", "reference", "greedy", None), ("dijkstra", "reference", "dijkstra", None),
                   ("vin_lengths", "reference", "vin", None)]
    assert not any(r["method"] == "se" for r in rows)  # `se` is only the paper's SE
    paper = _section(lines, "paper")
    se_paper = next(x for x in paper if x.startswith("SE: GNN + HER"))
    assert "no result yet" in se_paper and se_paper.split("|")[1].split() == ["1.00M", "68.4", "+-", "4.4", "-", "75.9",
                                                                            "1.04", "0.66"]
    sv_line = next(x for x in paper if x.startswith("SV: GNN + HER"))
    assert sv_line.split("|")[1].split()[-3:] == ["76.4", "1.03", "0.68"]
    assert " gnn " in sv_line
    (variant,) = _section(lines, "variant")
    assert variant.startswith("SE: GoalVIN + HER (variant)") and " vin " in variant
    assert variant.split("|")[1].split()[:2] == ["-", "-"]  # the paper's SE is not beside the GoalVIN variant
    assert [x.split("  ")[0] for x in _section(lines, "reference")] == [
        "greedy geometric walker + visited set", "Dijkstra (optimum)", "GoalVIN, costs = edge lengths"]


def test_minigrid_variants_and_the_maskable_ppo_peer(tmp_path, capsys):
    for placement in ("baseline", "sv", "sv_block", "se", "maskable_ppo"):
        _eval(tmp_path, MG, f"{placement}-s0", placement, 0, 0.9, config={})
    rows, lines = _table(tmp_path, MG, capsys)
    assert [(r["method"], r["setting"]) for r in rows] == [
        ("baseline", "paper"), ("sv", "paper"), ("se", "paper"), ("sv_block", "variant"), ("maskable_ppo", "reference")]
    assert "policy" not in rows[0] and "success_2cm" not in rows[0]  # taxi and Fetch columns only
    assert _section(lines, "variant")[0].startswith("SV, block only")
    assert _section(lines, "reference")[0].startswith("MaskablePPO")
    assert setting_of("anything_new") == "variant"


def _figure(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    import matplotlib.pyplot as plt

    closed: list[Any] = []
    real = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: (closed.append(fig), real(fig))[1])
    return closed


def test_figure_3a_puts_the_variants_in_a_second_panel_with_references_flat(tmp_path, monkeypatch):
    pytest.importorskip("matplotlib")
    for s in (0, 1):
        _eval(tmp_path, FETCH, f"baseline-s{s}", "baseline", s, 0.9, config={}, curve=[0.1, 0.5, 0.9])
        _eval(tmp_path, FETCH, f"se-s{s}", "se", s, 0.9, config={}, curve=[0.3, 0.8, 0.95])
        _eval(tmp_path, FETCH, f"se_targets-s{s}", "se_targets", s, 1.0, config={}, curve=[0.6, 1.0, 1.0])
        _eval(tmp_path, FETCH, f"p_controller_targets-s{s}", "p_controller_targets", s, 1.0 - 0.1 * s)
    curves = collect_curves(FETCH, tmp_path)
    levels = reference_levels(FETCH, tmp_path)
    assert set(curves) == {"baseline", "se", "se_targets"} and levels == {"p_controller_targets": pytest.approx(0.95)}
    closed = _figure(monkeypatch)
    out = plot_curves(FETCH, curves, tmp_path / "fig.png", references=levels)
    assert Path(out).stat().st_size > 1000
    (fig,) = closed
    left, right = fig.axes
    labels = [[ln.get_label() for ln in ax.get_lines()] for ax in fig.axes]
    assert labels[0] == ["SAC + HER (baseline) (2 seeds)", "SE: SAC + HER (2 seeds)"]  # the paper's rows only
    assert "SE + g* targets: SAC + HER (2 seeds)" in labels[1] and "SAC + HER (baseline) (as on the left)" in labels[1]
    flat = next(ln for ln in right.get_lines() if ln.get_label().startswith("P-controller"))
    assert np.allclose(flat.get_ydata(), 0.95) and "95.0 %" in flat.get_label()
    # no variant: one panel (Figure 3a's own four rows)
    closed.clear()
    plot_curves(FETCH, {k: v for k, v in curves.items() if k != "se_targets"}, tmp_path / "one.png", references=levels)
    assert len(closed[0].axes) == 1
    assert any(ln.get_label().startswith("P-controller") for ln in closed[0].axes[0].get_lines())


def test_rows_say_which_bn_grounding_they_ran_with_and_warn_when_the_paper_rows_differ(tmp_path, capsys):
    zone = {"tau_reach": 0.03, "window": 15}
    for s in (0, 1):
        _eval(tmp_path, FETCH, f"baseline-s{s}", "baseline", s, 0.9, config={"env_config": None})
        _eval(tmp_path, FETCH, f"baseline-s{s}", "sv", s, 0.9, config={"env_config": None})  # an older file: its run's
        _eval(tmp_path, FETCH, f"se-s{s}", "se", s, 0.95, config={"env_config": zone}, env_config=zone)
    _eval(tmp_path, FETCH, "sl-s0", "sl", 0, 0.9, config={"env_config": zone}, env_config=zone)
    _eval(tmp_path, FETCH, "sl-s1", "sl", 1, 0.9, config={"env_config": None}, env_config=None)
    rows, lines = _table(tmp_path, FETCH, capsys)
    by = {r["method"]: r for r in rows}
    assert by["baseline"]["env_config"] == {} and by["sv"]["env_config"] == {}
    assert by["se"]["env_config"] == {"tau_reach": 0.03, "window": 15}
    assert by["sl"]["env_config"] is None and by["sl"]["env_config_runs"] == [zone, {}]
    assert "Domain options (the BN's grounding): SE: tau_reach=0.03 window=15." in lines
    assert any(line.startswith("Domain options") and "SL: differs between its seeds" in line for line in lines)
    assert lines[-1].startswith("Warning: the paper's SV, SE and SL rows were not evaluated with one BN")

    for s in (0, 1):  # SV evaluated with SE's zone, SL retrained with it: one BN, no warning
        _eval(tmp_path, FETCH, f"baseline-s{s}", "sv", s, 0.9, config={"env_config": None}, env_config=zone)
        _eval(tmp_path, FETCH, f"sl-s{s}", "sl", s, 0.9, config={"env_config": zone}, env_config=zone)
    rows, lines = _table(tmp_path, FETCH, capsys)
    assert not any(line.startswith("Warning") for line in lines)
    assert "Domain options (the BN's grounding): SV, SE, SL: tau_reach=0.03 window=15." in lines


def test_a_table_of_default_options_has_no_grounding_notes(tmp_path, capsys):
    _eval(tmp_path, FETCH, "se-s0", "se", 0, 0.95, config={"env_config": None})
    rows, lines = _table(tmp_path, FETCH, capsys)
    assert rows[0]["env_config"] == {} and not any(line.startswith(("Domain options", "Warning")) for line in lines)
