"""The nodes a :class:`~precondrl.core.bn.PreconditionBN` is declared from, and what it evaluates to.

Nodes: :class:`State` (x_i), :class:`Predicate` (phi_j), :class:`Subgoal` (sigma_k) and
:class:`StructuralAction` (an action with its legality rule rho_a). Results:
:class:`Evaluation` (one observation), :class:`BatchEvaluation` (a stack of them) and the
latch memory they are evaluated with, :class:`SubgoalTracker`. All are re-exported by
:mod:`precondrl.core.bn` and :mod:`precondrl`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from precondrl.core.rules import Rule

if TYPE_CHECKING:
    from precondrl.core.bn import PreconditionBN

__all__ = [
    "BatchEvaluation",
    "Evaluation",
    "Predicate",
    "State",
    "StructuralAction",
    "Subgoal",
    "SubgoalTracker",
]

@dataclass(frozen=True)
class State:
    """A state node x_i: a named, cheap function of the observation.

    Args:
        name: unique node name.
        fn: ``obs -> value``. Write it with ``obs[..., i]`` style indexing so the same function
            also works on a stacked batch of observations (used by ``evaluate_batch``).
        source: ``"obs"`` (default) or ``"env"`` to read the unwrapped env instead, for domains
            whose observation lacks a quantity. ``"env"`` states cannot be batch-evaluated.
        doc: one line for spec cards and drawings.
    """

    name: str
    fn: Callable[[Any], Any]
    source: Literal["obs", "env"] = "obs"
    doc: str = ""


@dataclass(frozen=True)
class Predicate:
    """A boolean predicate phi_j over its parent states: ``fn(*parent_values) -> bool``.

    ``fn`` must be a pure function of its parents: :meth:`PreconditionBN.evaluate` calls it once per
    distinct value of its parent states and remembers the result. It must also accept batches
    (leading axis N) for :meth:`PreconditionBN.evaluate_batch`.
    """

    name: str
    parents: tuple[str, ...]
    fn: Callable[..., Any]
    doc: str = ""


@dataclass(frozen=True)
class Subgoal:
    """An ordered task milestone sigma_k, a rule over predicates and other subgoals.

    ``latch=True`` keeps the subgoal true for the rest of the episode once it held (needed under
    partial observability: an opened door stays opened when it leaves the view).
    """

    name: str
    rule: str | Rule
    latch: bool = False
    doc: str = ""


@dataclass(frozen=True)
class StructuralAction:
    """A structural action with its legality rule rho_a.

    Args:
        name: unique name (several structural actions may share one env action id, e.g.
            ``pickup_key`` and ``pickup_ball`` both use MiniGrid's ``pickup``).
        action: the env action id it executes.
        rule: boolean expression over predicate and subgoal names.
        serves: the subgoal this action advances; when set, the gates only auto-fire it while
            that subgoal is the active one (g*).
        fire_when: optional further condition (an expression like ``rule``) for the verifier
            (SV) to fire the action *on its own* for a policy that did not propose it: SV
            auto-fires it only where ``rule & fire_when`` holds. Legality (blocking, masks,
            ``action_masks()``) stays ``rule``, and SE and SL's labels fire wherever the rule
            holds (their policy cannot fire structural actions, so holding one back could leave
            the task unsolvable). For actions whose effect depends on where they happen, e.g.
            dropping a key: legal on many cells, worth doing unprompted for a BN-unaware
            policy on few.
        effect: optional expression over predicate and subgoal names that should hold right
            after the action ran where its rule held (``pickup_key`` -> ``"carrying_key"``).
            Never read by the gates; :func:`precondrl.check_bn` runs the real env to test that the
            rule is sound (rule true -> effect) and complete (rule false -> no effect).
    """

    name: str
    action: int
    rule: str | Rule
    serves: str | None = None
    doc: str = ""
    fire_when: str | Rule | None = None
    effect: str | Rule | None = None


@dataclass(frozen=True)
class Evaluation:
    """phi(s), sigma(s), rho(s) and g* for one observation. Arrays are read-only.

    ``key`` identifies the BN state exactly: the predicate then subgoal bits packed into an int
    (bit i is ``bits[i]``). Everything else here is a function of it, so placements memoise per key.
    """

    predicates: np.ndarray
    subgoals: np.ndarray
    legal: np.ndarray
    active_subgoal: int
    key: int
    bn: PreconditionBN = field(repr=False, compare=False)
    fireable: np.ndarray = field(repr=False)  # legal & fire_when: what the gates may fire on their own

    @property
    def bits(self) -> tuple[bool, ...]:
        """Predicates then subgoals, the layout rules are compiled against."""
        return tuple(bool(b) for b in np.concatenate([self.predicates, self.subgoals]))

    def values(self) -> dict[str, bool]:
        """Predicate and subgoal values by name (a new dict)."""
        return dict(self._value_items)

    @cached_property
    def _value_items(self) -> tuple[tuple[str, bool], ...]:
        return tuple(zip(self.bn.predicate_names + self.bn.subgoal_names, self.bits, strict=True))

    @cached_property
    def active_subgoal_name(self) -> str | None:
        """Name of g*, or None once every subgoal holds."""
        names = self.bn.subgoal_names
        return names[self.active_subgoal] if self.active_subgoal < len(names) else None

    @property
    def legal_names(self) -> tuple[str, ...]:
        """Names of the structural actions whose rule holds."""
        return tuple(sa.name for sa, ok in zip(self.bn.structural, self.legal, strict=True) if ok)

    @cached_property
    def action_mask(self) -> np.ndarray:
        """Legality over the env's full action space (read-only, cached per predicate state)."""
        return self.bn.mask_for_key(self.key, self.legal)

    @property
    def features(self) -> np.ndarray:
        """concat(phi, sigma) as float32, the SL head's input."""
        return np.concatenate([self.predicates, self.subgoals]).astype(np.float32)


@dataclass(frozen=True)
class BatchEvaluation:
    """phi, sigma, rho and g* for N observations: shapes (N, k), (N, m), (N, |A_struct|), (N,).

    ``fireable`` (N, |A_struct|): legal and its ``fire_when`` holds (what the gates may auto-fire).
    """

    predicates: np.ndarray
    subgoals: np.ndarray
    legal: np.ndarray
    active_subgoal: np.ndarray
    action_mask: np.ndarray
    fireable: np.ndarray


class SubgoalTracker:
    """Latched subgoal memory for one env (shape ``(m,)``) or N envs (shape ``(N, m)``)."""

    __slots__ = ("latched", "_zero", "key")  # read and written on every evaluation

    def __init__(self, n_subgoals: int, n_envs: int | None = None) -> None:
        shape = (n_subgoals,) if n_envs is None else (n_envs, n_subgoals)
        self.latched = np.zeros(shape, dtype=bool)
        self._zero = self.latched.copy()
        self.key = self.latched.tobytes()  # the latches as a memo key (single env); kept in step by the BN

    def reset(self, index: int | np.ndarray | None = None) -> None:
        """Forget every latch (or those of the envs in ``index``)."""
        if index is None:
            self.latched = self._zero.copy()
        else:
            self.latched[index] = False
        self.key = self.latched.tobytes()
