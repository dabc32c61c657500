"""Goal HER replay of navigation moves, sampled in minibatches grouped by goal.

:class:`HERReplay` relabels with the ``future`` strategy (an achieved node later in the same
episode); relabelled goals are restricted to ``goal_pool`` (the training endpoints) so held-out
endpoints never become training goals. Each goal in a minibatch is trained on its HER segment plus
``uniform_per_goal`` transitions drawn from the whole buffer (valid: the reward does not depend on
the goal except through termination), or with ``sweep`` on every distinct move stored so far (one
forward already values every node, so a goal's full Bellman backup over the known moves is nearly
free). A :class:`GoalBatch` also says which stretches really reached their goal, whose return then
bounds ``Q*`` from below.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from precondrl.agents.graph_tensors import GNNConfigError

__all__ = ["GoalBatch", "HERReplay"]


@dataclass
class GoalBatch:
    """A minibatch grouped by goal: ``goals[i]`` is trained on transitions ``node[i], slot[i], nxt[i]``.

    ``reach[i] > 0`` says that the first ``reach[i]`` transitions of goal ``i`` are one contiguous
    stretch of a real episode that ends on the goal (its return is a lower bound of ``Q*``).
    """

    goals: np.ndarray
    node: list[np.ndarray]
    slot: list[np.ndarray]
    nxt: list[np.ndarray]
    n_relabelled: int = 0
    reach: list[int] = field(default_factory=list)


class HERReplay:
    """Ring buffer of navigation transitions with episode-aware HER (``future``) relabelling.

    Transitions of one episode are added together (:meth:`add_episode`) so an episode is contiguous;
    each remembers the absolute index one past its episode's end.

    It also keeps the set of distinct moves ever stored (``(node, slot) -> next node``; street moves
    are deterministic), so a goal can be trained on every move seen so far (``sample(sweep=True)``):
    one GNN forward per goal already yields values for every node, so a full Bellman sweep over the
    known moves costs little more than a few transitions.

    Args:
        capacity: maximum transitions kept (oldest dropped first).
        n_nodes, n_slots: graph size and move slots (max out-degree; the move table grows if needed).
        goal_pool: ``(N,)`` bool: nodes allowed as (relabelled) training goals; None = all.

    Raises:
        GNNConfigError: capacity < 1.
    """

    def __init__(self, capacity: int, n_nodes: int, n_slots: int = 1, *, goal_pool: np.ndarray | None = None) -> None:
        if int(capacity) < 1 or int(n_slots) < 1:
            raise GNNConfigError(f"replay capacity and n_slots must be >= 1, got {capacity!r}, {n_slots!r}")
        if int(n_nodes) < 1:
            raise GNNConfigError(f"n_nodes must be >= 1, got {n_nodes!r}")
        self.capacity, self.n_nodes = int(capacity), int(n_nodes)
        self.move_next = np.full((self.n_nodes, int(n_slots)), -1, dtype=np.int64)  # -1: never seen
        self.node = np.zeros(self.capacity, dtype=np.int32)
        self.slot = np.zeros(self.capacity, dtype=np.int8)
        self.nxt = np.zeros(self.capacity, dtype=np.int32)
        self.goal = np.zeros(self.capacity, dtype=np.int32)
        self.ep_end = np.zeros(self.capacity, dtype=np.int64)
        self.total = 0
        pool = np.ones(self.n_nodes, dtype=bool) if goal_pool is None else np.asarray(goal_pool, dtype=bool)
        if pool.shape != (self.n_nodes,) or not pool.any():
            raise GNNConfigError(f"goal_pool must be a non-empty (n_nodes,) bool mask, got shape {pool.shape}")
        self.goal_pool = pool

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    def add_episode(self, node: Sequence[int], slot: Sequence[int], nxt: Sequence[int], goal: Sequence[int]) -> None:
        """Append one episode's moves (equal-length sequences; empty is a no-op).

        Raises:
            GNNConfigError: lengths differ, or the episode is longer than the buffer.
        """
        k = len(node)
        if not (len(slot) == len(nxt) == len(goal) == k):
            raise GNNConfigError(f"episode arrays differ in length: {k}, {len(slot)}, {len(nxt)}, {len(goal)}")
        if k == 0:
            return
        if k > self.capacity:
            raise GNNConfigError(f"an episode of {k} moves does not fit a replay of capacity {self.capacity}")
        idx = (self.total + np.arange(k)) % self.capacity
        self.node[idx], self.slot[idx], self.nxt[idx], self.goal[idx] = node, slot, nxt, goal
        self.total += k
        self.ep_end[idx] = self.total
        width = int(np.max(slot)) + 1
        if width > self.move_next.shape[1]:  # a wider move table than declared: grow it
            grown = np.full((self.n_nodes, width), -1, dtype=np.int64)
            grown[:, : self.move_next.shape[1]] = self.move_next
            self.move_next = grown
        self.move_next[np.asarray(node), np.asarray(slot)] = nxt

    def _at(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.node[idx], self.slot[idx], self.nxt[idx]

    def moves(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every distinct move stored so far: ``(node, slot, next)`` arrays."""
        n, k = np.nonzero(self.move_next >= 0)
        return n, k, self.move_next[n, k]

    def _oldest(self) -> int:
        return max(0, self.total - self.capacity)

    def sample(
        self, rng: np.random.Generator, n_goals: int, *, her_ratio: float = 0.8, uniform_per_goal: int = 256,
        max_segment: int = 256, sweep: bool = False,
    ) -> GoalBatch:
        """Draw ``n_goals`` anchor transitions; relabel each (prob ``her_ratio``) with a future achieved node.

        Each goal's transitions are the anchor's episode segment up to that goal (the HER
        transitions) plus ``uniform_per_goal`` uniform buffer transitions, or (``sweep``) every
        distinct move stored.

        Raises:
            GNNConfigError: the buffer is empty or an argument is out of range.
        """
        if len(self) == 0:
            raise GNNConfigError("the replay is empty; collect transitions before sampling")
        if n_goals < 1 or not 0.0 <= her_ratio <= 1.0 or uniform_per_goal < 0:
            raise GNNConfigError(f"bad sample args n_goals={n_goals}, her_ratio={her_ratio}, uniform_per_goal={uniform_per_goal}")
        lo, size, cap = self._oldest(), len(self), self.capacity
        swept = self.moves() if sweep else None
        goals: list[Any] = []
        nodes: list[Any] = []
        slots: list[Any] = []
        nxts: list[Any] = []
        reach: list[Any] = []
        n_rel = 0
        for _ in range(n_goals):
            t = lo + int(rng.integers(size))
            end = int(self.ep_end[t % cap])
            seg_end = end
            goal = int(self.goal[t % cap])
            if rng.random() < her_ratio:
                fut = (np.arange(t, min(end, t + max_segment))) % cap
                ok = fut[self.goal_pool[self.nxt[fut]]]
                if ok.size:
                    j = int(ok[rng.integers(ok.size)])
                    goal = int(self.nxt[j])
                    seg_end = t + int((j - t % cap) % cap) + 1
                    n_rel += 1
            seg = np.arange(t, min(seg_end, t + max_segment)) % cap
            reach.append(len(seg) if self.nxt[seg[-1]] == goal else 0)
            goals.append(goal)
            extra = swept if swept is not None else self._at((lo + rng.integers(size, size=uniform_per_goal)) % cap)
            for out, a, b in zip((nodes, slots, nxts), self._at(seg), extra, strict=True):
                out.append(np.concatenate([a, b]).astype(np.int64))
        return GoalBatch(np.asarray(goals, dtype=np.int64), nodes, slots, nxts, n_rel, reach)

    def state_dict(self) -> dict[str, Any]:
        """The buffer's arrays and counters (numpy; for a checkpoint)."""
        keys = ("node", "slot", "nxt", "goal", "ep_end", "total", "goal_pool", "capacity", "move_next")
        return {k: getattr(self, k) for k in keys}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s arrays (a checkpoint without the move table rebuilds it).

        Raises:
            GNNConfigError: the checkpoint's capacity differs from this buffer's.
        """
        if int(state["capacity"]) != self.capacity:
            raise GNNConfigError(f"checkpoint replay capacity {state['capacity']} != configured {self.capacity}")
        for k in ("node", "slot", "nxt", "goal", "ep_end", "goal_pool"):
            setattr(self, k, np.asarray(state[k]).copy())
        self.total = int(state["total"])
        if "move_next" in state:
            self.move_next = np.asarray(state["move_next"]).copy()
        else:  # checkpoints from before the move table: rebuild it from the kept transitions
            live = np.arange(len(self))
            self.move_next[self.node[live], self.slot[live]] = self.nxt[live]

