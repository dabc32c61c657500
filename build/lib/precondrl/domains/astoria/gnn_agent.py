"""The taxi trainer as an :class:`~precondrl.agents.base.Agent` of ``precondrl train`` runs, and its spec."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.agents.base import AgentSpec
from precondrl.agents.graph_tensors import GNNConfigError
from precondrl.domains.astoria.gnn_config import GNNHERConfig
from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer

__all__ = ["SPEC", "GNNRunAgent"]


class GNNRunAgent:
    """The trainer behind a run directory of ``precondrl train`` (its files in the run's ``agent/`` folder).

    Args:
        config: the trainer's config (the run's placement in it).
    """

    checkpoint = "agent/checkpoint.pt"

    def __init__(self, config: GNNHERConfig) -> None:
        self.config = config
        self.trainer: GNNHERTrainer | None = None
        self.session_steps = 0  # env steps the last learn() trained

    def learn(self, run_dir: str | os.PathLike[str] | None = None, *, resume: bool = False,
              progress: bool = False) -> list[dict[str, Any]]:
        """Train to ``config.steps`` (a run directory's trainer resumes from its checkpoint when there is one).

        Returns:
            No rows: the trainer logs its own (``agent/metrics.jsonl``).
        """
        self.trainer = GNNHERTrainer(self.config, run_dir=None if run_dir is None else Path(run_dir) / "agent")
        step0 = self.trainer.env_steps
        self.trainer.train()
        self.session_steps = self.trainer.env_steps - step0
        return []

    def load(self, path: str | os.PathLike[str]) -> None:
        """The trainer of the run whose checkpoint is ``path`` (``RUN/agent/checkpoint.pt``)."""
        self.trainer = GNNHERTrainer(self.config, run_dir=Path(path).parent)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the trainer's checkpoint to ``path``.

        Raises:
            GNNConfigError: nothing was trained or loaded yet.
        """
        if self.trainer is None:
            raise GNNConfigError("no trainer yet: learn() or load() first")
        return self.trainer.save(path)

    def act(self, obs: np.ndarray, masks: np.ndarray | None = None, deterministic: bool = True) -> np.ndarray:
        """Greedy move slots for a batch of taxi observations (masks do not apply: the placement's wrapper gates).

        Raises:
            GNNConfigError: nothing was trained or loaded yet.
        """
        if self.trainer is None:
            raise GNNConfigError("no trainer yet: learn() or load() first")
        return np.array([self.trainer.policy(o) for o in np.atleast_2d(obs)])


SPEC = AgentSpec("gnn_her", GNNHERConfig, GNNRunAgent.checkpoint, steps_field="steps",
                 train_fields={"placement": "--placement", "steps": "--steps", "seed": "--seed"})
"""The taxi's GNN + HER trainer as the experiments see it (built by the taxi domain)."""
