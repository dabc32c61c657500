"""The placement wrappers' transition memo: one :class:`Node` per BN state, linked by observation keys.

A placement wrapper (:class:`~precondrl.placements.wrappers.Observer` and its subclasses) needs,
at every step, the BN's evaluation of the new observation, its action mask, its ``info`` entry
and its decision for the policy's action. All of them are functions of the BN state
(:attr:`~precondrl.core.bn.Evaluation.key`), and with the BN's ``memo_key`` (which determines
every state value) the next BN state is a function of this one and of the next observation's
key. :class:`TransitionMemo` keeps a :class:`Node` per BN state and the edges between them, so
a step seen before costs two dict lookups and the memo key, and no BN evaluation.

``TransitionMemo(enabled=False)`` keeps nothing: every step evaluates the BN and decides again
(what ``Observer(..., memoize=False)`` runs, to check the memo against).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from precondrl.core.bn import Evaluation, PreconditionBN
from precondrl.placements.gate import Decision

__all__ = ["MAX_NODES", "MAX_TRANSITIONS", "Node", "TransitionMemo"]

MAX_NODES = 65536
"""Default cap on the BN states a wrapper remembers."""

MAX_TRANSITIONS = 262144
"""Default cap on the remembered transitions (edges between nodes)."""


class Node:
    """What a wrapper caches per BN state (``Evaluation.key``, predicates and subgoals).

    The tracker's latches after an evaluation are its latched subgoals, so they too are a
    function of the node. (A slotted class: its attributes are read on every step.)

    Attributes:
        ev: the BN's evaluation.
        mask: ``info["action_mask"]`` (read-only).
        info: ``info["precond"]`` of a step without an event (copied into each step's info, never mutated).
        decisions: policy action -> (executed env action, the decision if it is an event, else None).
        next: memo key of the next observation -> next node.
        latched, latch_key: the tracker after this evaluation.
    """

    __slots__ = ("ev", "mask", "info", "decisions", "next", "latched", "latch_key")

    def __init__(self, ev: Evaluation, info: dict[str, Any], latched: np.ndarray, latch_key: bytes) -> None:
        self.ev = ev
        self.mask: np.ndarray = ev.action_mask
        self.info = info
        self.decisions: dict[int, tuple[int, Decision | None]] = {}
        self.next: dict[Any, Node] = {}
        self.latched = latched
        self.latch_key = latch_key


def _no_memo_key(obs: Any) -> None:
    """Stands in for a BN without ``memo_key`` (or a disabled memo): no transition is remembered."""
    return None


class TransitionMemo:
    """The nodes of one wrapper and the transitions between them.

    Args:
        bn: the wrapper's BN (its ``memo_key`` keys the transitions).
        enabled: False: remember nothing (a fresh node per evaluation, no transitions).
        max_nodes, max_transitions: caps; past them new states and steps are evaluated, not remembered.

    Attributes:
        key: ``obs -> key`` of the next observation for :attr:`Node.next` (None: not remembered).
        n_transitions: how many transitions are remembered.
    """

    def __init__(self, bn: PreconditionBN, *, enabled: bool = True, max_nodes: int = MAX_NODES,
                 max_transitions: int = MAX_TRANSITIONS) -> None:
        self.enabled = bool(enabled)
        self.key = (bn.memo_key or _no_memo_key) if self.enabled else _no_memo_key
        self.max_nodes, self.max_transitions = int(max_nodes), int(max_transitions)
        self.n_transitions = 0
        self._nodes: dict[int, Node] = {}

    def node_of(self, ev: Evaluation, placement: str, latched: np.ndarray, latch_key: bytes) -> Node:
        """The node of ``ev``'s BN state (created on first sight, with the tracker as it is after ``ev``)."""
        node = self._nodes.get(ev.key)
        if node is None:
            node = Node(ev, {"active_subgoal": ev.active_subgoal_name, "event": None, "placement": placement},
                        latched, latch_key)
            if self.enabled and len(self._nodes) < self.max_nodes:
                self._nodes[ev.key] = node
        return node

    def link(self, node: Node, key: Any, nxt: Node) -> None:
        """Remember that the observation keyed ``key`` after ``node`` leads to ``nxt`` (if keyed and there is room)."""
        if key is not None and self.n_transitions < self.max_transitions:
            node.next[key] = nxt
            self.n_transitions += 1

    def __len__(self) -> int:
        """How many BN states are remembered."""
        return len(self._nodes)
