"""The precondition Bayesian network (paper section 3.1), deterministic case.

States x_i -> boolean predicates phi_j -> subgoals sigma_k -> one legality rule rho_a per
structural action. Everything else that the env accepts is navigation. This object is the one
source of truth: masks, gates, SL labels, traces and explanations are all derived from it.

Example:
    >>> import numpy as np
    >>> bn = PreconditionBN(
    ...     n_actions=3,
    ...     states=[State("x", lambda obs: obs[..., 0])],
    ...     predicates=[Predicate("near", ("x",), lambda x: x < 1.0)],
    ...     subgoals=[Subgoal("done", "near", latch=True)],
    ...     structural=[StructuralAction("grab", 2, "near & ~done")],
    ... )
    >>> bn.navigation
    (0, 1)
    >>> ev = bn.evaluate(np.array([0.5]))   # near holds, so "done" holds and grab is illegal
    >>> ev.values(), ev.legal_names, ev.active_subgoal_name
    ({'near': True, 'done': True}, (), None)
    >>> bn.evaluate(np.array([2.0])).action_mask.tolist()
    [True, True, False]
"""

from __future__ import annotations

import copy
import difflib
import math
import operator
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np

from precondrl.core.errors import (
    BNValidationError,
    CycleError,
    ObservationError,
    ObservationLayoutError,
    PrecondError,
    RuleSyntaxError,
    UnknownNameError,
    check_discrete_action,
    describe,
)
from precondrl.core.memo import DEFAULT_SIZE, EvalCache, Hit
from precondrl.core.rules import RESERVED_NAMES, Rule, parse_rule

__all__ = [
    "BatchEvaluation",
    "Evaluation",
    "Explanation",
    "PreconditionBN",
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


@dataclass(frozen=True)
class Explanation:
    """Why an action is legal or not, in terms of its rule's parents."""

    action: int
    kind: Literal["navigation", "structural", "inert"]
    legal: bool
    rules: tuple[tuple[str, str, bool, tuple[tuple[str, bool], ...]], ...]
    active_subgoal: str | None
    fire_when: tuple[tuple[str, str, bool], ...] = ()  # (action, condition, holds) for actions that have one

    def __str__(self) -> str:
        """The explanation as lines of text (the rules, their literals and any ``fire_when``)."""
        if self.kind == "navigation":
            return f"action {self.action} is navigation: always legal, never gated"
        if self.kind == "inert":
            return f"action {self.action} is neither navigation nor structural: masked out"
        lines = [f"action {self.action} is {'LEGAL' if self.legal else 'ILLEGAL'} (g* = {self.active_subgoal})"]
        for name, text, ok, lits in self.rules:
            held = ", ".join(f"{n}={'T' if v else 'F'}" for n, v in lits)
            lines.append(f"  {name}: {text!r} is {'true' if ok else 'false'} because {held}")
        for name, text, ok in self.fire_when:
            lines.append(f"  {name} fires on its own only when {text!r}, which is {'true' if ok else 'false'}")
        return "\n".join(lines)


def _no_parents(parts: Any) -> tuple[()]:
    """The memo key of a predicate without parent states (a constant)."""
    return ()


def _frozen(bits: Sequence[bool]) -> np.ndarray:
    """``bits`` as a read-only bool array."""
    out = np.array(bits, dtype=bool)
    out.flags.writeable = False
    return out


def _bit_mask(bits: Iterable[bool]) -> int:
    """``bits`` packed into an int, bit i set iff ``bits[i]``: an exact key of the BN state."""
    return sum(1 << i for i, b in enumerate(bits) if b)


MAX_ACTIONS = 1 << 20
"""Largest ``n_actions`` a BN accepts (it allocates masks and names over every action id)."""


def _bad_state(vals: Sequence[Any]) -> int | None:
    """Index of the first state value that holds a NaN or an infinity or is complex, else None."""
    for i, v in enumerate(vals):
        if isinstance(v, np.ndarray | np.generic):
            kind = v.dtype.kind
            if kind == "c" or kind == "f" and not np.isfinite(v).all():
                return i
        elif isinstance(v, float) and not math.isfinite(v) or isinstance(v, complex):
            return i
    return None


def _is_int(v: Any) -> bool:
    """A Python or numpy integer, not a bool (``True`` is an int to Python, never an action id here)."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def _node_tuple(nodes: Any, cls: type, what: str) -> tuple[Any, ...]:
    """``nodes`` as a tuple, each a ``cls``; raise naming the first that is not."""
    if isinstance(nodes, str | bytes | cls) or not isinstance(nodes, Iterable):
        raise BNValidationError(f"{what} must be a list of {cls.__name__} nodes, got {describe(nodes)}; "
                                f"write {what}=[{cls.__name__}(...), ...]")
    out = tuple(nodes)
    for i, node in enumerate(out):
        if not isinstance(node, cls):
            raise BNValidationError(f"{what}[{i}] must be a {cls.__name__}, got {type(node).__name__} {describe(node)}")
    return out


def _parse(rule: Any, owner: str, field: str = "rule") -> Rule:
    """parse_rule, with the node that owns the rule named in the error."""
    try:
        return parse_rule(rule)
    except RuleSyntaxError as e:
        raise RuleSyntaxError(f"{owner}: {e}" if field == "rule" else f"{owner}, {field}: {e}") from None


def _suggest(name: str, known: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(known), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


class PreconditionBN:
    """A deterministic precondition BN for one env; validated at construction.

    Args:
        n_actions: size of the env's Discrete action space.
        states, predicates, subgoals, structural: the nodes (see the node classes).
        navigation: the navigation action ids; default every id that is not structural.
            Ids that are neither are "inert" (masked out by SE and ``action_masks()``).
        noop_action: an id with no effect, used by SV to replace a blocked structural action.
        action_names: optional names of the env's actions, for traces and drawings.
        name: the BN's name.
        memo_key: optional cheap function of one observation whose (hashable) value determines
            every state value, e.g. ``lambda o: o["image"][2:5, 4:7].tobytes()`` when all states
            read that patch. :meth:`evaluate` then looks its memo up by this key alone and reads
            the states only on a miss. A key that misses a state's input gives wrong results:
            check it against the same BN built with ``cache=False`` on real rollouts (as the
            domain tests do).
        cache: True (default): :meth:`evaluate` remembers what it computed in an
            :class:`~precondrl.core.memo.EvalCache` (:attr:`cache`); False: every call is
            :meth:`evaluate_reference`, from the states, remembering nothing (``memo_key`` unused).
        cache_size: the most entries each of the cache's tables keeps.

    Raises:
        BNValidationError: (or a subclass) naming the node and the fix.
    """

    def __init__(
        self,
        *,
        n_actions: int,
        states: Sequence[State],
        predicates: Sequence[Predicate],
        subgoals: Sequence[Subgoal] = (),
        structural: Sequence[StructuralAction],
        navigation: Sequence[int] | None = None,
        noop_action: int | None = None,
        action_names: Sequence[str] | None = None,
        name: str = "bn",
        memo_key: Callable[[Any], Any] | None = None,
        cache: bool = True,
        cache_size: int = DEFAULT_SIZE,
    ) -> None:
        if not isinstance(name, str):
            raise BNValidationError(f"the BN's name must be a string, got {describe(name)}")
        self.name = name
        if memo_key is not None and not callable(memo_key):
            raise BNValidationError(f"memo_key must be a function of the observation, got {describe(memo_key)}")
        if not isinstance(cache, bool | np.bool_):
            raise BNValidationError(f"cache must be True or False, got {describe(cache)}")
        if not _is_int(cache_size) or cache_size < 1:
            raise BNValidationError(f"cache_size must be a positive int (entries per memo table), got {describe(cache_size)}")
        self._memo_key = memo_key
        if not _is_int(n_actions) or n_actions < 1:
            raise BNValidationError(
                f"n_actions must be a positive int (the size of the env's Discrete action space), got {describe(n_actions)}")
        if n_actions > MAX_ACTIONS:
            raise BNValidationError(f"n_actions={n_actions} is too large: the BN keeps a mask over every action id, "
                                    f"so it supports at most {MAX_ACTIONS} ids")
        self.n_actions = int(n_actions)
        self.states = _node_tuple(states, State, "states")
        self.predicates = _node_tuple(predicates, Predicate, "predicates")
        self.subgoals = _node_tuple(subgoals, Subgoal, "subgoals")
        self.structural = _node_tuple(structural, StructuralAction, "structural")
        if action_names is None:
            self.action_names: tuple[str, ...] = tuple(f"a{i}" for i in range(self.n_actions))
        else:
            if isinstance(action_names, str | bytes) or not isinstance(action_names, Iterable):
                raise BNValidationError(f"action_names must be a list of {self.n_actions} strings, got {describe(action_names)}")
            self.action_names = tuple(action_names)
            for i, a in enumerate(self.action_names):
                if not isinstance(a, str):
                    raise BNValidationError(f"action_names[{i}] must be a string, got {describe(a)}")
        self._check_names()
        self._check_actions(navigation, noop_action)
        self.state_names = tuple(s.name for s in self.states)
        self.predicate_names = tuple(p.name for p in self.predicates)
        self.subgoal_names = tuple(g.name for g in self.subgoals)
        self._state_index = {n: i for i, n in enumerate(self.state_names)}
        self._state_fns = tuple(st.fn for st in self.states)
        self._has_env_states = any(st.source == "env" for st in self.states)
        if memo_key is not None and self._has_env_states:
            raise BNValidationError("memo_key sees only the observation, but some states read the env (source='env'); "
                                    "drop memo_key or make those states functions of the observation")
        self._pred_parent_idx = tuple(tuple(self._state_index[p] for p in pr.parents) for pr in self.predicates)
        # each predicate's memo, keyed by its parents' state bytes (most predicates read one small state)
        self._pred_key = tuple(operator.itemgetter(*idx) if idx else _no_parents for idx in self._pred_parent_idx)
        self._bit_index = {n: i for i, n in enumerate(self.predicate_names + self.subgoal_names)}
        self.subgoal_rules = tuple(_parse(g.rule, f"subgoal {g.name!r}") for g in self.subgoals)
        self.rules = tuple(_parse(sa.rule, f"structural action {sa.name!r}") for sa in self.structural)
        self.fire_rules = tuple(None if sa.fire_when is None else _parse(sa.fire_when, f"structural action {sa.name!r}", "fire_when")
                                for sa in self.structural)
        self.effect_rules = tuple(None if sa.effect is None else _parse(sa.effect, f"structural action {sa.name!r}", "effect")
                                  for sa in self.structural)
        self._check_rule_names()
        self._subgoal_order = self._topological_subgoals()
        self._compiled_subgoals = tuple(r.compile(self._bit_index) for r in self.subgoal_rules)
        self._compiled_rules = tuple(r.compile(self._bit_index) for r in self.rules)
        self._compiled_fire = tuple(None if r is None else r.compile(self._bit_index) for r in self.fire_rules)
        self._latch = np.array([g.latch for g in self.subgoals], dtype=bool)
        self._serves = tuple(
            None if sa.serves is None else self.subgoal_names.index(sa.serves) for sa in self.structural
        )
        self._struct_action = np.array([sa.action for sa in self.structural], dtype=np.int64)
        self._base_mask = np.zeros(self.n_actions, dtype=bool)
        self._base_mask[list(self.navigation)] = True
        self._cache = EvalCache(len(self.predicates), int(cache_size)) if cache else None
        self._obs_key = memo_key if cache else None  # what the hot path reads: None without a key or a cache

    # ---------------------------------------------------------------- validation
    def _check_names(self) -> None:
        seen: dict[str, str] = {}
        for kind, nodes in (
            ("state", self.states),
            ("predicate", self.predicates),
            ("subgoal", self.subgoals),
            ("structural action", self.structural),
        ):
            for node in nodes:
                if (not isinstance(node.name, str) or not node.name.isascii() or not node.name.isidentifier()
                        or node.name.lower() in RESERVED_NAMES):
                    raise BNValidationError(
                        f"{kind} name {describe(node.name)} must be an identifier (ASCII letters, digits, '_'; not "
                        "and/or/not/true/false) so rules can name it"
                    )
                if not isinstance(node.doc, str):
                    raise BNValidationError(f"{kind} {node.name!r}: doc must be a string, got {describe(node.doc)}")
                if node.name in seen:
                    raise BNValidationError(
                        f"name {node.name!r} is declared twice (as {seen[node.name]} and as {kind}); names must be unique"
                    )
                seen[node.name] = kind
        for st in self.states:
            if not isinstance(st.source, str) or st.source not in ("obs", "env"):
                raise BNValidationError(f"state {st.name!r}: source must be 'obs' or 'env', got {describe(st.source)}")
            if not callable(st.fn):
                raise BNValidationError(f"state {st.name!r}: fn must be callable (obs -> value), got {describe(st.fn)}")
        state_names = {s.name for s in self.states}
        for pr in self.predicates:
            if not callable(pr.fn):
                raise BNValidationError(
                    f"predicate {pr.name!r}: fn must be callable (parent values -> bool), got {describe(pr.fn)}")
            if isinstance(pr.parents, str):
                raise BNValidationError(
                    f"predicate {pr.name!r}: parents must be a tuple of state names, got the string {pr.parents!r}; "
                    f"write ({pr.parents!r},)"
                )
            if not isinstance(pr.parents, tuple | list):
                raise BNValidationError(
                    f"predicate {pr.name!r}: parents must be a tuple of state names, got {describe(pr.parents)}")
            for p in pr.parents:
                if not isinstance(p, str):
                    raise BNValidationError(
                        f"predicate {pr.name!r}: parent {describe(p)} must be a state name (a string)")
                if p not in state_names:
                    raise UnknownNameError(
                        f"predicate {pr.name!r} has parent {p!r}, which is not a state{_suggest(p, state_names)}; "
                        "declare it as a State or fix the name"
                    )
        for g in self.subgoals:
            if not isinstance(g.latch, bool | np.bool_):
                raise BNValidationError(f"subgoal {g.name!r}: latch must be True or False, got {describe(g.latch)}")
        for sa in self.structural:
            if sa.serves is not None and not isinstance(sa.serves, str):
                raise BNValidationError(
                    f"structural action {sa.name!r}: serves must be a subgoal name or None, got {describe(sa.serves)}")
        if not self.structural:
            raise BNValidationError("the BN declares no structural action; a BN without one gates nothing")

    def _check_actions(self, navigation: Sequence[int] | None, noop_action: int | None) -> None:
        n = self.n_actions
        if len(self.action_names) != n:
            raise BNValidationError(f"action_names has {len(self.action_names)} entries, n_actions is {n}")
        struct_ids = set()
        for sa in self.structural:
            if sa.rule is None:
                raise BNValidationError(f"structural action {sa.name!r} has no rule; give it one, e.g. 'true'")
            if not _is_int(sa.action):
                raise BNValidationError(
                    f"structural action {sa.name!r}: action id {describe(sa.action)} must be an int in 0..{n - 1}")
            if not 0 <= sa.action < n:
                raise BNValidationError(
                    f"structural action {sa.name!r}: action id {sa.action!r} is out of range for n_actions={n}"
                )
            struct_ids.add(int(sa.action))
        if navigation is None:
            nav = tuple(i for i in range(n) if i not in struct_ids)
        else:
            if isinstance(navigation, str | bytes) or not isinstance(navigation, Iterable):
                raise BNValidationError(f"navigation must be a list of action ids, got {describe(navigation)}")
            raw = tuple(navigation)
            for a in raw:
                if not _is_int(a):
                    raise BNValidationError(f"navigation action {describe(a)} must be an int in 0..{n - 1}")
            nav = tuple(int(a) for a in raw)
            for a in nav:
                if not 0 <= a < n:
                    raise BNValidationError(f"navigation action {a} is out of range for n_actions={n}")
                if a in struct_ids:
                    names = [sa.name for sa in self.structural if sa.action == a]
                    raise BNValidationError(
                        f"action {a} is declared both navigation and structural ({', '.join(names)}); "
                        "remove it from one of them"
                    )
            if len(set(nav)) != len(nav):
                raise BNValidationError(f"navigation lists an action twice: {list(nav)}")
        if not nav:
            raise BNValidationError(
                "the BN has no navigation action: the SE policy would have nothing to choose and a mask could be "
                "empty; declare at least one navigation action"
            )
        if noop_action is not None:
            if not _is_int(noop_action):
                raise BNValidationError(f"noop_action {describe(noop_action)} must be an int in 0..{n - 1} or None")
            if not 0 <= noop_action < n:
                raise BNValidationError(f"noop_action {noop_action} is out of range for n_actions={n}")
            if noop_action in struct_ids:
                raise BNValidationError(f"noop_action {noop_action} is a structural action; pick an inert action")
        self.navigation: tuple[int, ...] = nav
        self.structural_ids: tuple[int, ...] = tuple(sorted(struct_ids))
        self.inert: tuple[int, ...] = tuple(i for i in range(n) if i not in struct_ids and i not in nav)
        self.structural_mask = np.isin(np.arange(n), self.structural_ids)  # over the full action space
        self.structural_mask.flags.writeable = False
        self.noop_action = noop_action

    def _check_rule_names(self) -> None:
        preds, subs = set(self.predicate_names), set(self.subgoal_names)
        known = preds | subs
        for g, rule in zip(self.subgoals, self.subgoal_rules, strict=True):
            for n in rule.names():
                if n not in known:
                    raise UnknownNameError(
                        f"subgoal {g.name!r}: rule {str(rule)!r} names {n!r}, which is neither a predicate nor a "
                        f"subgoal{_suggest(n, known)}"
                    )
        for sa, rule, fire, effect in zip(self.structural, self.rules, self.fire_rules, self.effect_rules, strict=True):
            for what, r in (("rule", rule), ("fire_when", fire), ("effect", effect)):
                for n in r.names() if r is not None else ():
                    if n not in known:
                        raise UnknownNameError(
                            f"structural action {sa.name!r}: {what} {str(r)!r} names {n!r}, which is neither a "
                            f"predicate nor a subgoal{_suggest(n, known)}"
                        )
            if sa.serves is not None and sa.serves not in subs:
                raise UnknownNameError(
                    f"structural action {sa.name!r} serves {sa.serves!r}, which is not a subgoal{_suggest(sa.serves, subs)}"
                )

    def _topological_subgoals(self) -> tuple[int, ...]:
        idx = {n: i for i, n in enumerate(self.subgoal_names)}
        deps = [sorted(idx[n] for n in r.names() if n in idx) for r in self.subgoal_rules]
        order: list[int] = []
        state = [0] * len(deps)  # 0 new, 1 on stack, 2 done
        for root in range(len(deps)):  # depth-first, with an explicit stack (no recursion limit on long chains)
            if state[root]:
                continue
            path, todo = [root], [iter(deps[root])]
            state[root] = 1
            while path:
                d = next(todo[-1], None)
                if d is None:
                    state[path[-1]] = 2
                    order.append(path.pop())
                    todo.pop()
                elif state[d] == 1:
                    cyc = path[path.index(d):] + [d]
                    raise CycleError(
                        "subgoals form a cycle: " + " -> ".join(self.subgoal_names[j] for j in cyc)
                        + "; a subgoal may depend only on predicates and subgoals that do not depend on it"
                    )
                elif state[d] == 0:
                    state[d] = 1
                    path.append(d)
                    todo.append(iter(deps[d]))
        return tuple(order)

    def __deepcopy__(self, memo: dict[int, Any]) -> PreconditionBN:
        """The BN itself: it is immutable after validation, and its cache is shared on purpose."""
        return self

    # ---------------------------------------------------------------- structure
    @property
    def memo_key(self) -> Callable[[Any], Any] | None:
        """The constructor's ``memo_key`` (its value determines every state value), or None."""
        return self._memo_key

    @property
    def cache(self) -> EvalCache | None:
        """The memo tables :meth:`evaluate` fills (``stats()``, ``clear()``); None for ``cache=False``."""
        return self._cache

    def uncached(self) -> PreconditionBN:
        """This BN as if built with ``cache=False``: every evaluation is :meth:`evaluate_reference`.

        A shallow copy that shares everything else (nodes, rules; a NoisyBN's generator and base
        BN), for a BN built elsewhere (a domain's ``make_bn()``) to check the memoised path against.
        """
        twin = copy.copy(self)
        twin._cache, twin._obs_key = None, None
        return twin

    @property
    def serves(self) -> tuple[int | None, ...]:
        """Per structural action, the index of the subgoal it serves (its ``serves``), or None."""
        return self._serves

    @property
    def n_predicates(self) -> int:
        """How many predicates phi_j the BN has."""
        return len(self.predicates)

    @property
    def n_subgoals(self) -> int:
        """How many subgoals sigma_k the BN has."""
        return len(self.subgoals)

    @property
    def feature_dim(self) -> int:
        """Length of concat(phi, sigma)."""
        return len(self.predicates) + len(self.subgoals)

    def kind_of(self, action: int) -> Literal["navigation", "structural", "inert"]:
        """Whether env action ``action`` is navigation, structural or inert."""
        if action in self.structural_ids:
            return "structural"
        return "navigation" if action in self.navigation else "inert"

    def new_tracker(self, n_envs: int | None = None) -> SubgoalTracker:
        """Fresh latches for one env (``n_envs=None``) or for ``n_envs`` envs (:meth:`evaluate_batch`)."""
        return SubgoalTracker(len(self.subgoals), n_envs)

    def reseed(self, seed: int | None) -> None:
        """Hook for stochastic BNs (:class:`~precondrl.core.noisy.NoisyBN`), called at ``reset(seed=...)``.

        Placement wrappers call it; a deterministic BN has nothing to seed.
        """

    def rule_text(self, i: int) -> str:
        """The legality rule of structural action ``i`` as text."""
        return str(self.rules[i])

    def edges(self) -> list[tuple[str, str]]:
        """Parent -> child edges of the DAG (states, predicates, subgoals, actions)."""
        out = [(p, pr.name) for pr in self.predicates for p in pr.parents]
        for g, r in zip(self.subgoals, self.subgoal_rules, strict=True):
            out += [(n, g.name) for n in sorted(r.names())]
        for sa, r, f in zip(self.structural, self.rules, self.fire_rules, strict=True):
            names = r.names() | (f.names() if f is not None else set())
            out += [(n, sa.name) for n in sorted(names)]
        return out

    # ---------------------------------------------------------------- evaluation
    def _state_values(self, obs: Any, env: Any) -> list[Any]:
        if not self._has_env_states:
            return [f(obs) for f in self._state_fns]
        out = []
        for st in self.states:
            if st.source == "env":
                if env is None:
                    raise BNValidationError(
                        f"state {st.name!r} reads the env (source='env'); pass env= to evaluate()"
                    )
                out.append(st.fn(env.unwrapped))
            else:
                out.append(st.fn(obs))
        return out

    # error paths (never run on a valid observation)
    def _shapes(self, vals: Sequence[Any]) -> str:
        return ", ".join(f"{n}={np.shape(v) if isinstance(v, np.ndarray | np.generic) else type(v).__name__}"
                         for n, v in zip(self.state_names, vals, strict=False))

    def _state_error(self, obs: Any, env: Any, cause: Exception) -> ObservationLayoutError:
        """Name the state that could not read ``obs`` (states are cheap and pure: read them again one by one)."""
        name, source = "?", "obs"
        for st in self.states:
            try:
                st.fn(env.unwrapped if st.source == "env" else obs)
            except Exception as e:
                name, source, cause = st.name, st.source, e
                break
        if source == "env":
            return ObservationLayoutError(
                f"BN {self.name!r}: state {name!r} (source='env') could not read the env {describe(env)} "
                f"({type(cause).__name__}: {cause}); pass the env the state was written for as env=")
        return ObservationLayoutError(
            f"BN {self.name!r}: state {name!r} could not read the observation {describe(obs)} "
            f"({type(cause).__name__}: {cause}); pass observations with the layout the BN's states read")

    def _predicate_error(self, vals: Sequence[Any], cause: Exception, *, batch: bool) -> ObservationLayoutError:
        """Name the predicate that failed on these state values (predicates are pure: run them again)."""
        name, parents = "?", tuple(self.state_names)
        for pr, idx in zip(self.predicates, self._pred_parent_idx, strict=True):
            try:
                v = pr.fn(*[vals[i] for i in idx])
                if batch:
                    np.asarray(v, dtype=bool)
                else:
                    bool(v)
            except Exception as e:
                name, parents, cause = pr.name, pr.parents, e
                break
        got = ", ".join(f"{p}={describe(vals[self._state_index[p]], 60)}" for p in parents)
        fix = ("stack N observations along the first axis" if batch
               else "pass one observation (evaluate_batch takes a stack of them)")
        return ObservationLayoutError(
            f"BN {self.name!r}: predicate {name!r} failed on its state values {got} "
            f"({type(cause).__name__}: {cause}); {fix} with the layout the BN's states read")

    def _bad_state_error(self, i: int, value: Any, obs: Any) -> ObservationError:
        if np.iscomplexobj(value):
            return ObservationLayoutError(
                f"BN {self.name!r}: state {self.state_names[i]!r} is {describe(value, 60)}, a complex number, read from "
                f"the observation {describe(obs)}; states must be real: pass a real-valued observation")
        return ObservationError(
            f"BN {self.name!r}: state {self.state_names[i]!r} is {describe(value, 60)}, not finite, read from the "
            f"observation {describe(obs)}; the BN's predicates are not defined on NaN or infinite states: "
            "check the env's observation (or clip it) before the BN evaluates it")

    def evaluate(self, obs: Any, *, env: Any = None, tracker: SubgoalTracker | None = None) -> Evaluation:
        """Evaluate phi(s), sigma(s), rho(s) and g* for one observation.

        Predicates must be pure functions of their parent states: the result is memoised on the
        state values (and latches), so a step costs a few state reads and one dict lookup (with
        ``memo_key``, the key and one lookup). With ``cache=False`` this is :meth:`evaluate_reference`.

        Args:
            obs: one observation.
            env: the env, needed only by states with ``source="env"``.
            tracker: latched-subgoal memory; read and updated in place. Without it nothing latches.
        """
        key_fn = self._obs_key
        if key_fn is not None:  # the hot path: the key, one lookup, one count
            cache: EvalCache = self._cache  # type: ignore[assignment]  # set whenever key_fn is
            if tracker is None:
                table = cache.untracked
            else:  # the latches rarely change, and their keys are interned: usually the last table
                latch_key = tracker.key
                table = cache.last_table if latch_key is cache.last_latch_key else cache.observation_table(latch_key)
            try:  # free in Python >= 3.11 unless it raises: the hit path does no other check
                mk = key_fn(obs)
                hit = table.get(mk)
            except PrecondError:
                raise
            except Exception as e:  # an observation memo_key cannot read (wrong type, shape, dtype)
                raise self._memo_key_error(obs, e) from e
            if hit is None:
                hit = self._evaluate_states(obs, env, tracker)
                cache.remember_observation(table, mk, hit)
            else:
                cache.observation_hits += 1
        elif self._cache is not None:
            hit = self._evaluate_states(obs, env, tracker)
        else:
            return self.evaluate_reference(obs, env=env, tracker=tracker)
        if tracker is not None and hit[2] is not tracker.key:  # the same (interned) key: the latches held
            # cached latch arrays are read-only and shared: swap the reference, copy-on-write in reset()
            tracker.latched, tracker.key = hit[1], hit[2]  # type: ignore[assignment]  # set whenever tracker is
        return hit[0]

    def evaluate_reference(self, obs: Any, *, env: Any = None, tracker: SubgoalTracker | None = None) -> Evaluation:
        """:meth:`evaluate` by the definitions, remembering nothing (what ``cache=False`` runs).

        States, then predicates, then subgoals in topological order (a latched one stays true),
        then the rules rho, g* (the first unmet subgoal) and the action mask
        (:attr:`Evaluation.action_mask`: navigation, plus the env action of each legal rule).
        The memoised path must agree with it everywhere; the tests check that on real rollouts.
        Same arguments, errors and tracker update as :meth:`evaluate`.
        """
        vals = self._checked_states(obs, env)
        values: dict[str, bool] = {}
        try:
            for pr, idx in zip(self.predicates, self._pred_parent_idx, strict=True):
                values[pr.name] = bool(pr.fn(*[vals[i] for i in idx]))
        except PrecondError:
            raise
        except Exception as e:
            raise self._predicate_error(vals, e, batch=False) from e
        latched = None if tracker is None else tracker.latched
        for j in self._subgoal_order:
            held = latched is not None and self.subgoals[j].latch and bool(latched[j])
            values[self.subgoal_names[j]] = held or self.subgoal_rules[j].evaluate(values)
        legal = [rule.evaluate(values) for rule in self.rules]
        fireable = [ok and (f is None or f.evaluate(values)) for ok, f in zip(legal, self.fire_rules, strict=True)]
        pred = [values[n] for n in self.predicate_names]
        sub = [values[n] for n in self.subgoal_names]
        g_star = next((j for j, held in enumerate(sub) if not held), len(sub))
        ev = Evaluation(_frozen(pred), _frozen(sub), _frozen(legal), g_star, _bit_mask(pred + sub), self,
                        _frozen(fireable))
        if tracker is not None:
            tracker.latched = tracker.latched | (ev.subgoals & self._latch)
            tracker.key = tracker.latched.tobytes()
        return ev

    def _checked_states(self, obs: Any, env: Any) -> list[Any]:
        """The state values of ``obs``, checked finite and real (errors name the state)."""
        try:
            vals = self._state_values(obs, env)
        except PrecondError:
            raise
        except Exception as e:
            raise self._state_error(obs, env, e) from e
        bad = _bad_state(vals)
        if bad is not None:
            raise self._bad_state_error(bad, vals[bad], obs)
        return vals

    def _evaluate_states(self, obs: Any, env: Any, tracker: SubgoalTracker | None) -> Hit:
        """Read the states and return the (memoised) evaluation with the tracker's next latches."""
        try:  # free unless it raises
            vals = [f(obs) for f in self._state_fns] if not self._has_env_states else self._state_values(obs, env)
        except PrecondError:
            raise
        except Exception as e:
            raise self._state_error(obs, env, e) from e
        cache: EvalCache = self._cache  # type: ignore[assignment]  # only called with a cache
        try:
            try:  # the hot path: numpy states (arrays and scalars) keyed by their bytes
                parts = [v.tobytes() for v in vals]
            except AttributeError:
                parts = [v.tobytes() if isinstance(v, np.ndarray | np.generic) else v for v in vals]
            parts.append(None if tracker is None else tracker.key)
            full_key = tuple(parts)
            key: tuple[Any, ...] | None = full_key
            hit = cache.states.get(full_key)
        except TypeError:  # unhashable state values: evaluate without memoisation
            key, hit = None, None
        if hit is not None:
            cache.states_hits += 1
            return hit
        cache.states_misses += 1
        # a new state: check its values once (a NaN state is never memoised, so it always gets here)
        bad = _bad_state(vals)
        if bad is not None:
            raise self._bad_state_error(bad, vals[bad], obs)
        hit = self._from_predicates(self._predicate_bits(vals, None if key is None else parts),
                                    None if tracker is None else tracker.latched)
        return hit if key is None else cache.store(cache.states, key, hit)

    def _predicate_bits(self, vals: list[Any], parts: list[Any] | None) -> tuple[bool, ...]:
        """phi(s) from the state values; memoised per predicate on its parents' ``parts`` (hashable) if given."""
        try:  # free unless a predicate raises (state values of the wrong shape or dtype)
            if parts is None:
                return tuple(bool(pr.fn(*[vals[i] for i in idx]))
                             for pr, idx in zip(self.predicates, self._pred_parent_idx, strict=True))
            cache: EvalCache = self._cache  # type: ignore[assignment]  # parts are given only with a cache
            state_key = tuple(parts[:len(self.states)])  # parts may end with the tracker's key
            hit = cache.predicate_bits.get(state_key)
            if hit is not None:
                cache.predicate_bits_hits += 1
                return hit
            cache.predicate_bits_misses += 1
            out = []
            for pr, idx, get_key, memo in zip(self.predicates, self._pred_parent_idx, self._pred_key, cache.predicate,
                                              strict=True):
                k = get_key(parts)
                b = memo.get(k)
                if b is None:
                    cache.predicate_misses += 1
                    b = cache.store(memo, k, bool(pr.fn(*[vals[i] for i in idx])))
                else:
                    cache.predicate_hits += 1
                out.append(b)
        except PrecondError:
            raise
        except Exception as e:
            raise self._predicate_error(vals, e, batch=False) from e
        return cache.store(cache.predicate_bits, state_key, tuple(out))

    def _from_predicates(self, pbits: tuple[bool, ...], latched: np.ndarray | None) -> Hit:
        """The evaluation (subgoals, rho, g*) and the next latches from predicate bits and latches.

        Memoised on (bits, latches), a handful of distinct keys: states with the same predicate
        values share one :class:`Evaluation`.
        """
        cache = self._cache
        if cache is None:
            return self._derive(pbits, latched)
        key = (pbits, None if latched is None else latched.tobytes())
        hit = cache.bits.get(key)
        if hit is None:
            cache.bits_misses += 1
            return cache.store(cache.bits, key, self._derive(pbits, latched))
        cache.bits_hits += 1
        return hit

    def _derive(self, pbits: tuple[bool, ...], latched: np.ndarray | None) -> Hit:
        """Subgoals (latched), rho, fireable and g* from the predicate bits, with the next latches."""
        lat = None if latched is None else latched.tolist()
        k = len(pbits)
        bits = list(pbits) + [False] * len(self.subgoals)
        for j in self._subgoal_order:
            v = self._compiled_subgoals[j](bits)
            if lat is not None and self._latch[j] and lat[j]:
                v = True
            bits[k + j] = v
        legal = [f(bits) for f in self._compiled_rules]
        fire = [ok and (f is None or f(bits)) for ok, f in zip(legal, self._compiled_fire, strict=True)]
        sub = _frozen(bits[k:])
        unmet = np.flatnonzero(~sub)
        g = int(unmet[0]) if unmet.size else len(self.subgoals)
        ev = Evaluation(_frozen(pbits), sub, _frozen(legal), g, _bit_mask(bits), self, _frozen(fire))
        if latched is None:
            return ev, None, None
        new_latched = latched | (sub & self._latch)
        new_latched.flags.writeable = False
        return ev, new_latched, new_latched.tobytes() if self._cache is None else self._cache.latch_key(new_latched)

    def _memo_key_error(self, obs: Any, cause: Exception) -> ObservationLayoutError:
        return ObservationLayoutError(
            f"BN {self.name!r}: memo_key could not read the observation {describe(obs)} "
            f"({type(cause).__name__}: {cause}); pass one observation with the layout the BN's states read")

    def evaluate_batch(
        self, obs: Any, *, tracker: SubgoalTracker | None = None, n: int | None = None
    ) -> BatchEvaluation:
        """Evaluate N stacked observations at once (vector envs); no Python loop over envs per rule.

        Args:
            obs: a batch (array or dict of arrays with a leading axis N).
            tracker: a ``SubgoalTracker(m, N)``, read and updated in place.
            n: batch size, when it cannot be read off ``obs``.
        """
        if any(st.source == "env" for st in self.states):
            raise BNValidationError("evaluate_batch cannot read env states (source='env'); evaluate one env at a time")
        vals = self._checked_states(obs, None)
        try:
            cols = [
                np.asarray(pr.fn(*[vals[i] for i in idx]), dtype=bool)
                for pr, idx in zip(self.predicates, self._pred_parent_idx, strict=True)
            ]
        except PrecondError:
            raise
        except Exception as e:
            raise self._predicate_error(vals, e, batch=True) from e
        if n is None:
            n = int(np.shape(cols[0])[0]) if cols and np.ndim(cols[0]) else 1
        elif not _is_int(n) or n < 0:
            raise ObservationLayoutError(f"evaluate_batch: n must be the batch size (an int >= 0), got {describe(n)}")
        k, m = len(self.predicates), len(self.subgoals)
        bits = np.zeros((n, k + m), dtype=bool)
        for j, c in enumerate(cols):
            try:
                bits[:, j] = np.broadcast_to(c.reshape(-1) if c.ndim else c, (n,))
            except ValueError:
                raise ObservationLayoutError(
                    f"evaluate_batch: predicate {self.predicate_names[j]!r} gave shape {c.shape} for a batch of {n} "
                    f"observations (states: {self._shapes(vals)}); stack N observations along the first axis "
                    "and write states with obs[..., i] indexing") from None
        latched = tracker.latched if tracker is not None else None
        if latched is not None and np.shape(latched) != (n, m):
            raise ObservationLayoutError(
                f"evaluate_batch: the tracker holds latches of shape {np.shape(latched)} but the batch has {n} "
                f"observations and the BN {m} subgoals; use bn.new_tracker({n})")
        for j in self._subgoal_order:
            v = self.subgoal_rules[j].evaluate_batch(bits, self._bit_index)
            if latched is not None and self._latch[j]:
                v = v | latched[:, j]
            bits[:, k + j] = v
        legal = np.stack([r.evaluate_batch(bits, self._bit_index) for r in self.rules], axis=1)
        fire = legal.copy()
        for i, r in enumerate(self.fire_rules):
            if r is not None:
                fire[:, i] &= r.evaluate_batch(bits, self._bit_index)
        sub = bits[:, k:]
        if tracker is not None:
            np.logical_or(tracker.latched, sub & self._latch, out=tracker.latched)
        unmet = ~sub
        g = np.where(unmet.any(axis=1), unmet.argmax(axis=1), m) if m else np.zeros(n, dtype=np.int64)
        mask = np.tile(self._base_mask, (n, 1))
        for a in self.structural_ids:
            mask[:, a] = legal[:, self._struct_action == a].any(axis=1)
        return BatchEvaluation(bits[:, :k], sub, legal, g, mask, fire)

    def mask_for_key(self, key: int, legal: np.ndarray) -> np.ndarray:
        """The action mask of the BN state ``key`` (an :attr:`Evaluation.key`) whose rules gave ``legal``.

        Read-only; remembered per key in the cache's ``mask`` table.
        """
        cache = self._cache
        if cache is None:
            return self._mask_of(legal)
        hit = cache.mask.get(key)
        if hit is None:
            cache.mask_misses += 1
            return cache.store(cache.mask, key, self._mask_of(legal))
        cache.mask_hits += 1
        return hit

    def _mask_of(self, legal: Sequence[bool] | np.ndarray) -> np.ndarray:
        """Navigation, plus the env action of every legal structural rule (read-only)."""
        mask = self._base_mask.copy()
        for i, ok in enumerate(legal):
            if ok:
                mask[self._struct_action[i]] = True
        mask.flags.writeable = False
        return mask

    def action_mask(self, obs: Any, *, env: Any = None, tracker: SubgoalTracker | None = None) -> np.ndarray:
        """Legality over the full action space (navigation always legal, inert never)."""
        return self.evaluate(obs, env=env, tracker=tracker).action_mask

    # ---------------------------------------------------------------- explanation
    def explain(self, action: int, obs: Any | Evaluation, *, env: Any = None,
                tracker: SubgoalTracker | None = None) -> Explanation:
        """Which parents held and why ``action`` is legal or not.

        Latched subgoals need the episode's history: pass the wrapper's evaluation
        (``bn.explain(a, env.get_wrapper_attr("evaluation"))``) or a ``tracker`` that has seen the
        episode (it is not advanced); from a bare observation, latches count as unmet.

        Example:
            ``print(bn.explain(5, obs))`` ->
            ``action 5 is ILLEGAL ... toggle_door: 'front_is_locked_door & carrying_key' is false because ...``
        """
        self.check_action(action)
        if isinstance(obs, Evaluation):
            ev = obs
        else:
            ev = self.evaluate(obs, env=env, tracker=copy.deepcopy(tracker) if tracker is not None else None)
        kind = self.kind_of(action)
        values = ev.values()
        rules = tuple(
            (sa.name, str(r), bool(ev.legal[i]), tuple(r.literals(values)))
            for i, (sa, r) in enumerate(zip(self.structural, self.rules, strict=True))
            if sa.action == action
        )
        legal = kind == "navigation" or any(ok for _, _, ok, _ in rules)
        fire = tuple((sa.name, str(f), f.evaluate(values))
                     for sa, f in zip(self.structural, self.fire_rules, strict=True) if f is not None and sa.action == action)
        return Explanation(int(action), kind, legal, rules, ev.active_subgoal_name, fire)

    def check_action(self, action: Any) -> int:
        """Validate an env action id and return it as int.

        Raises:
            InvalidActionError: not an int in ``[0, n_actions)``.
        """
        return check_discrete_action(action, self.n_actions)

    # ---------------------------------------------------------------- drawing
    def to_dot(self) -> str:
        """Graphviz DOT source styled like the paper's Figure 1."""
        from precondrl.core.draw import to_dot

        return to_dot(self)

    def render(self, path: str) -> str:
        """Draw the BN to ``path`` (.png or .svg); uses graphviz when installed, else matplotlib."""
        from precondrl.core.draw import render

        return render(self, path)

    def spec(self) -> Mapping[str, Any]:
        """A JSON-able description of the BN (for run configs and docs)."""
        return {
            "name": self.name,
            "n_actions": self.n_actions,
            "navigation": list(self.navigation),
            "inert": list(self.inert),
            "states": [s.name for s in self.states],
            "predicates": {p.name: list(p.parents) for p in self.predicates},
            "subgoals": {g.name: {"rule": str(r), "latch": g.latch} for g, r in zip(self.subgoals, self.subgoal_rules, strict=True)},
            "structural": {
                sa.name: {"action": sa.action, "rule": str(r), "serves": sa.serves,
                          **({"fire_when": str(f)} if f is not None else {}),
                          **({"effect": str(e)} if e is not None else {})}
                for sa, r, f, e in zip(self.structural, self.rules, self.fire_rules, self.effect_rules, strict=True)
            },
        }
