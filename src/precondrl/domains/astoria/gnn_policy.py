"""Greedy taxi navigation from a goal-conditioned value net's cached per-goal Q tables."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from precondrl.agents.goal_gnn import GoalValueNet
from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors
from precondrl.domains.astoria.bn import target_node

__all__ = ["QTablePolicy"]


class QTablePolicy:
    """Greedy navigation from cached per-goal Q tables: ``policy(obs) -> move slot``.

    The goal is g*'s node (:func:`~precondrl.domains.astoria.bn.target_node`); the table for a
    goal is computed once (one GNN forward) and reused for the whole leg and later legs.

    Args:
        model: the trained :class:`~precondrl.agents.goal_gnn.GoalValueNet` (``GoalGNN``, ``GoalVIN``,
            ``GoalMetricGNN``).
        graph: the graph tensors.
        batch: goals per forward when precomputing.
        epsilon: probability of a uniformly random valid slot instead of the greedy one (0: greedy;
            0.05 is the classic DQN evaluation setting, which breaks deterministic cycles).
        seed: seed of the epsilon draws.

    Raises:
        GNNConfigError: ``epsilon`` outside [0, 1].
    """

    def __init__(
        self, model: GoalValueNet, graph: GraphTensors, *, batch: int = 32, epsilon: float = 0.0, seed: int | None = 0
    ) -> None:
        if not 0.0 <= float(epsilon) <= 1.0:
            raise GNNConfigError(f"epsilon must be in [0, 1], got {epsilon!r}")
        self.model, self.graph, self.batch = model, graph, int(batch)
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)
        self._tables: dict[int, np.ndarray] = {}

    def precompute(self, goals: Sequence[int]) -> None:
        """Compute the tables of many goals in batches."""
        todo = sorted({int(g) for g in goals if int(g) not in self._tables})
        with torch.no_grad():
            for i in range(0, len(todo), self.batch):
                chunk = todo[i : i + self.batch]
                q = self.model.q_values(self.graph, chunk).numpy()
                for g, t in zip(chunk, q, strict=True):
                    self._tables[g] = t

    def table(self, goal: int) -> np.ndarray:
        """``(N, D)`` Q table of one goal."""
        g = int(goal)
        if g not in self._tables:
            self.precompute([g])
        return self._tables[g]

    def clear(self) -> None:
        """Forget every cached table (the next :meth:`table` call recomputes from the current net)."""
        self._tables.clear()

    def cached(self) -> dict[int, np.ndarray]:
        """The tables computed since the last :meth:`clear` (a lagged actor: a checkpoint keeps them)."""
        return dict(self._tables)

    def restore(self, tables: dict[int, np.ndarray]) -> None:
        """Act from ``tables`` (from :meth:`cached`) until the next :meth:`clear`."""
        self._tables = {int(g): np.asarray(t) for g, t in tables.items()}

    def move(self, here: int, goal: int) -> int:
        """Slot from node ``here`` towards ``goal`` (greedy, or random with probability ``epsilon``)."""
        row = self.table(goal)[int(here)]
        if self.epsilon > 0.0 and self.rng.random() < self.epsilon:
            return int(self.rng.choice(np.flatnonzero(np.isfinite(row))))
        return int(np.argmax(row))

    def __call__(self, obs: np.ndarray) -> int:
        """The move slot for a taxi observation: towards g*'s node from the taxi's node."""
        o = np.asarray(obs)
        return self.move(int(o[0]), int(target_node(o)))
