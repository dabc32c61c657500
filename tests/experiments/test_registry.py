"""The registry's paper quotes against the paper itself."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from precondrl.experiments.registry import get_domain

PAPER_TEX = Path(__file__).resolve().parents[3] / "shared" / "spec" / "paper.tex"

# (method, env steps, success %, +- %, Dijkstra match %, path ratio, SPL)
TABLE_3 = [
    ("sv", 1e6, 70.8, 2.2, 76.4, 1.03, 0.68),
    ("se", 1e6, 68.4, 4.4, 75.9, 1.04, 0.66),
    ("sl", 6e6, 64.0, 2.1, 40.6, 1.11, 0.58),
]


def test_the_taxi_quotes_are_the_papers_table_3():
    r"""The paper's Table 3 (``paper.tex``, "Results on unseen endpoints never used as training goals")::

        SV: GNN  & $1$M & $70.8 \pm 2.2$ & $76.4$ & $1.03$ & $0.68$ \\
        SE: GNN  & $1$M & $68.4 \pm 4.4$ & $75.9$ & $1.04$ & $0.66$ \\
        SL: GNN  & $6$M & $64.0 \pm 2.1$ & $40.6$ & $1.11$ & $0.58$ \\

    (SE's route metrics once repeated SV's, and SL had none.)
    """
    paper = get_domain("astoria-taxi").paper
    assert set(paper) == {"sv", "se", "sl"}
    for method, steps, succ, std, match, ratio, spl in TABLE_3:
        p = paper[method]
        assert p["env_steps"] == steps
        assert p["success_mean"] == pytest.approx(succ / 100) and p["success_std"] == pytest.approx(std / 100)
        assert p["dijkstra_match"] == pytest.approx(match / 100)
        assert p["path_ratio"] == pytest.approx(ratio) and p["spl"] == pytest.approx(spl)
        assert math.isnan(p["norm_return"])  # the taxi table has no normalised return


@pytest.mark.skipif(not PAPER_TEX.is_file(), reason="the paper's source is not beside this checkout")
def test_table_3_above_is_read_from_the_paper_source():
    text = PAPER_TEX.read_text()
    rows = re.findall(r"(SV|SE|SL): GNN\s*&\s*\$(\d+)\$M\s*&\s*\$([\d.]+) \\pm ([\d.]+)\$\s*&\s*\$([\d.]+)\$\s*&"
                      r"\s*\$([\d.]+)\$\s*&\s*\$([\d.]+)\$", text)
    got = [(m.lower(), float(s) * 1e6, *(float(x) for x in rest)) for m, s, *rest in rows]
    assert got == TABLE_3


# ---------------------------------------------------------------------------------------------- placements, agents
def test_placements_hold_placements_only_and_every_agent_has_a_spec():
    from precondrl.experiments.registry import AGENTS, DOMAINS, PLACEMENTS, REFERENCE_ROWS, agent_spec

    assert "maskable_ppo" not in PLACEMENTS and not set(REFERENCE_ROWS) & set(PLACEMENTS)
    for env_id in DOMAINS:
        dom = get_domain(env_id)
        assert dom.agent in dom.agents and set(dom.agents) <= set(AGENTS)
        assert dom.build_agent is not None and (dom.rollout is not None or dom.evaluate is not None)
    pytest.importorskip("torch")
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("networkx")
    for name in AGENTS:
        spec = agent_spec(name)
        assert spec.name == name and spec.checkpoint.startswith(("checkpoint.", "agent/checkpoint."))
        cfg = spec.config(1000, 3, {})
        assert cfg[spec.steps_field] == 1000 and cfg["seed"] == 3


def test_bad_placement_and_agent_are_typed_errors_before_anything_is_written(tmp_path):
    from precondrl.experiments.registry import ReferenceRowError, UnknownAgentError, UnknownPlacementError
    from precondrl.experiments.runs import train

    cases = [("minigrid-om-1dlh", "bogus", None, UnknownPlacementError, "use one of baseline"),
             ("minigrid-om-1dlh", "baseline", "dqn", UnknownAgentError, "unknown agent 'dqn'"),
             ("fetch-pick-place", "baseline", "maskable_ppo", UnknownAgentError, "fetch-pick-place trains sac_her"),
             ("astoria-taxi", "greedy", None, ReferenceRowError, "reference row"),
             ("astoria-taxi", "dijkstra", None, ReferenceRowError, "reference row")]
    for env_id, placement, agent, err, match in cases:
        out = tmp_path / f"{env_id}-{placement}-{agent}"
        with pytest.raises(err, match=match):
            train(env_id, placement, 100, 0, out, agent=agent, progress=False)
        assert not out.exists(), (env_id, placement, agent)


def test_a_peer_agent_is_its_own_row():
    pytest.importorskip("stable_baselines3")
    from precondrl.experiments.runs import resolve_cell

    dom = get_domain("minigrid-om-1dlh")
    assert resolve_cell(dom, "baseline", "maskable_ppo")[0] == "maskable_ppo"
    assert resolve_cell(dom, "maskable_ppo")[1].name == "maskable_ppo"  # the suites' spelling
    assert resolve_cell(dom, "se")[1].name == "ppo_rnd"


def test_every_committed_run_config_loads():
    """Every ``config.json`` of a run under benchmarks/ loads as a RunConfig, writes back unchanged, and its
    agent's config, placement and agent resolve as the run recorded them."""
    import json

    from precondrl.experiments.registry import agent_spec
    from precondrl.experiments.run_config import RunConfig
    from precondrl.experiments.runs import resolve_cell

    pytest.importorskip("torch")
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("networkx")
    root = Path(__file__).resolve().parents[2] / "benchmarks"
    paths = [p for p in sorted(root.rglob("config.json")) if "env_id" in json.loads(p.read_text())]
    assert len([p for p in paths if "results" in p.parts]) >= 25
    for path in paths:
        raw = json.loads(path.read_text())
        cfg = RunConfig.from_dict(raw)
        assert cfg.to_dict() == raw, path
        spec = agent_spec(cfg.agent)
        spec.config_class(**{**cfg.agent_config, **({"net_arch": tuple(cfg.agent_config["net_arch"])}
                                                    if "net_arch" in cfg.agent_config else {})})
        assert resolve_cell(get_domain(cfg.env_id), cfg.placement, cfg.agent) == (cfg.placement, spec), path
