"""The agents package's layout: no domain imports, files of one concern (<= 500 lines), old import paths kept."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

AGENTS = Path(__file__).resolve().parents[2] / "src" / "precondrl" / "agents"
FORBIDDEN = ("precondrl.domains", "precondrl.experiments", "precondrl.cli")


def _imports(path: Path) -> list[tuple[int, str]]:
    """Every module an ``import`` or ``from ... import`` statement names (also inside functions)."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            out += [(node.lineno, node.module)]
            out += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return out


def test_agents_import_no_domain_experiment_or_cli_module():
    files = sorted(AGENTS.glob("*.py"))
    assert len(files) > 10
    bad = [f"{p.name}:{line}: {mod}" for p in files for line, mod in _imports(p) if mod.startswith(FORBIDDEN)]
    assert not bad, "agents must not import a domain (pass what they need in): " + "; ".join(bad)


def test_importing_every_agent_module_loads_no_domain():
    mods = sorted(f"precondrl.agents.{p.stem}" for p in AGENTS.glob("*.py") if p.stem not in ("__init__", "sb3"))
    code = ("import sys, importlib, precondrl\n"
            "before = set(sys.modules)\n"  # what the package itself loads (precondrl.check_bn, ...)
            f"for m in {mods!r}:\n"
            "    try:\n"
            "        importlib.import_module(m)\n"
            "    except ImportError:\n"
            "        pass\n"  # an optional extra (sb3, PyG) missing: its module is not what this test is about
            "print(sorted(m for m in set(sys.modules) - before if m.startswith(('precondrl.domains', 'precondrl.experiments'))))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]"


def test_every_agent_file_is_at_most_500_lines():
    sizes = {p.name: len(p.read_text().splitlines()) for p in AGENTS.glob("*.py")}
    assert all(n <= 500 for n in sizes.values()), {k: v for k, v in sizes.items() if v > 500}


def test_the_old_gnn_path_still_names_every_part():
    pytest.importorskip("torch")
    pytest.importorskip("networkx")
    from precondrl.agents import gnn
    from precondrl.agents.goal_vin import GoalVIN
    from precondrl.domains.astoria.gnn_config import GNNHERConfig
    from precondrl.domains.astoria.gnn_policy import QTablePolicy
    from precondrl.domains.astoria.gnn_trainer import CHECKPOINT, GNNHERTrainer

    assert (gnn.GoalVIN, gnn.GNNHERConfig, gnn.GNNHERTrainer, gnn.QTablePolicy, gnn.CHECKPOINT) == (
        GoalVIN, GNNHERConfig, GNNHERTrainer, QTablePolicy, CHECKPOINT)
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        gnn.Nope  # noqa: B018


def test_sac_module_keeps_the_names_checkpoints_and_scripts_use():
    pytest.importorskip("stable_baselines3")
    from precondrl.agents import action_log, sac_her, sac_hooks
    from precondrl.domains.fetch import SUCCESS_2CM

    # SB3 checkpoints pickle the policy class by its path: the old path still resolves
    assert sac_her.LayerNormCriticPolicy is sac_hooks.LayerNormCriticPolicy
    assert sac_her._write_action_log is action_log.write_action_log  # benchmarks/fetch/repair_action_log.py
    assert sac_her.ACTION_LOG == action_log.ACTION_LOG and sac_her.export_action_log is action_log.export_action_log
    assert sac_her.SUCCESS_RADIUS == SUCCESS_2CM  # the agent's success_2cm is the domain's


def test_every_agent_class_offers_the_agent_protocol():
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("networkx")
    import inspect

    from precondrl.agents.ppo_rnd import PPORND
    from precondrl.agents.sac_her import SACHERAgent
    from precondrl.agents.sb3 import MaskablePPOAgent
    from precondrl.domains.astoria.gnn_agent import GNNRunAgent

    for cls in (PPORND, SACHERAgent, MaskablePPOAgent, GNNRunAgent):
        for name in ("learn", "act", "save", "load"):
            assert callable(getattr(cls, name, None)), (cls.__name__, name)
        assert isinstance(cls.checkpoint, str)
        learn = inspect.signature(cls.learn).parameters
        assert {"run_dir", "resume", "progress"} <= set(learn), cls.__name__
        assert "masks" in inspect.signature(cls.act).parameters, cls.__name__


def test_every_precondrl_name_a_benchmark_script_imports_still_resolves():
    """Scripts under benchmarks/ keep working across the splits (re-exports, compatibility names)."""
    import importlib

    for mod in ("torch", "stable_baselines3", "networkx", "gymnasium_robotics", "minigrid"):
        pytest.importorskip(mod)
    root = AGENTS.parents[2] / "benchmarks"
    missing = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("precondrl"):
                module = importlib.import_module(node.module)
                for alias in node.names:
                    if not hasattr(module, alias.name):
                        try:
                            importlib.import_module(f"{node.module}.{alias.name}")
                        except ImportError:
                            missing.append(f"{path.relative_to(root)}: {node.module}.{alias.name}")
    assert not missing, missing
