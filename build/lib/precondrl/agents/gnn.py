"""Aliases: the graph agents' names at the ``precondrl.agents.gnn`` path, which pickled checkpoints and scripts use.

The parts live in :mod:`~precondrl.agents.graph_tensors`, :mod:`~precondrl.agents.goal_gnn`,
:mod:`~precondrl.agents.goal_vin` and :mod:`~precondrl.agents.goal_replay`; the taxi's trainer,
config and policy under the taxi domain (:mod:`precondrl.domains.astoria.gnn_trainer`,
:mod:`~precondrl.domains.astoria.gnn_config`, :mod:`~precondrl.domains.astoria.gnn_policy`). This
module re-exports the agent parts; the taxi names (``GNNHERTrainer``, ``GNNHERConfig``,
``QTablePolicy``, ...) resolve on first access from the taxi domain, so importing it loads no domain.
"""

from __future__ import annotations

import importlib
from typing import Any

from precondrl.agents.goal_gnn import GoalGNN, GoalValueNet
from precondrl.agents.goal_replay import GoalBatch, HERReplay
from precondrl.agents.goal_vin import VIN_BACKUPS, GoalVIN, VinBackup, vin_values
from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors

__all__ = ["VIN_BACKUPS", "GNNConfigError", "GoalBatch", "GoalGNN", "GoalVIN", "GoalValueNet", "GraphTensors",
           "HERReplay", "VinBackup", "vin_values"]

_TAXI = {  # name -> the taxi-domain module that defines it
    "GNNHERTrainer": "gnn_trainer", "CHECKPOINT": "gnn_trainer", "CONFIG": "gnn_trainer", "METRICS": "gnn_trainer",
    "GNNHERConfig": "gnn_config", "GNNPlacement": "gnn_config", "GNNArch": "gnn_config",
    "QTablePolicy": "gnn_policy",
}


def __getattr__(name: str) -> Any:
    """The taxi trainer's names, from :mod:`precondrl.domains.astoria` (imported on first access)."""
    if name in _TAXI:
        return getattr(importlib.import_module(f"precondrl.domains.astoria.{_TAXI[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
