"""Greedy taxi navigation from a goal-conditioned value net's cached per-goal Q tables."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from precondrl.agents.goal_gnn import GoalValueNet
from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors
from precondrl.domains.astoria.baselines import LegVisits
from precondrl.domains.astoria.bn import target_node

__all__ = ["QTablePolicy"]


class QTablePolicy:
    """Greedy navigation from cached per-goal Q tables: ``policy(obs) -> move slot``.

    The goal is g*'s node (:func:`~precondrl.domains.astoria.bn.target_node`); the table for a
    goal is computed once (one GNN forward) and reused for the whole leg and later legs.

    With ``avoid_revisits`` (the ``*_visited`` evaluation variants, never in training) the policy
    also keeps a visited set per leg, as the greedy walker's reference row does: it takes the best-Q
    move among those to nodes not yet visited on the leg, or, when every neighbour was visited, among
    those to the least-visited ones. That memory is a search heuristic the net does not learn, so
    its rows are variants, beside the greedy walker that has the same memory and no learning.

    Args:
        model: the trained :class:`~precondrl.agents.goal_gnn.GoalValueNet` (``GoalGNN``, ``GoalVIN``,
            ``GoalMetricGNN``).
        graph: the graph tensors.
        batch: goals per forward when precomputing.
        epsilon: probability of a uniformly random valid slot instead of the greedy one (0: greedy;
            0.05 is the classic DQN evaluation setting, which breaks deterministic cycles).
        seed: seed of the epsilon draws.
        avoid_revisits: prefer moves to nodes not yet visited on the leg (see above).

    Raises:
        GNNConfigError: ``epsilon`` outside [0, 1].
    """

    def __init__(
        self, model: GoalValueNet, graph: GraphTensors, *, batch: int = 32, epsilon: float = 0.0, seed: int | None = 0,
        avoid_revisits: bool = False,
    ) -> None:
        if not 0.0 <= float(epsilon) <= 1.0:
            raise GNNConfigError(f"epsilon must be in [0, 1], got {epsilon!r}")
        self.model, self.graph, self.batch = model, graph, int(batch)
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)
        self.avoid_revisits = bool(avoid_revisits)
        self._tables: dict[int, np.ndarray] = {}
        self._nbr = graph.nbr.numpy()
        self._legs = LegVisits()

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

    def reset(self) -> None:
        """Forget the visited set (a new episode; :func:`~precondrl.domains.astoria.baselines.run_episode` calls it)."""
        self._legs.reset()

    def row(self, here: int, goal: int) -> np.ndarray:
        """``(D,)`` Q of each move slot from ``here`` towards ``goal`` (invalid slots ``-inf``).

        With ``avoid_revisits`` it counts ``here`` as visited on the leg to ``goal`` (a new goal starts
        a new leg) and sets every slot outside the preferred ones to ``-inf``.
        """
        row = self.table(goal)[int(here)]
        if not self.avoid_revisits:
            return row
        here = int(here)
        counts = self._legs.visit(here, int(goal))
        valid = np.isfinite(row)
        if not valid.any():  # no way out: nothing to prefer
            return row
        visits = np.array([counts.get(int(j), 0) for j in self._nbr[here]])
        fewest = visits[valid].min()  # 0 where an unvisited neighbour is left
        return np.where(valid & (visits == fewest), row, -np.inf)

    def move(self, here: int, goal: int) -> int:
        """Slot from node ``here`` towards ``goal`` (greedy, or random with probability ``epsilon``)."""
        row = self.row(here, goal)
        if self.epsilon > 0.0 and self.rng.random() < self.epsilon:
            return int(self.rng.choice(np.flatnonzero(np.isfinite(row))))
        return int(np.argmax(row))

    def __call__(self, obs: np.ndarray) -> int:
        """The move slot for a taxi observation: towards g*'s node from the taxi's node."""
        o = np.asarray(obs)
        return self.move(int(o[0]), int(target_node(o)))
