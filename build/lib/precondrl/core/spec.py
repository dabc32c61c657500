"""Validation of a :class:`~precondrl.core.bn.PreconditionBN`'s declaration, run once at construction.

Each check raises a :class:`~precondrl.core.errors.BNValidationError` (or a subclass:
:class:`~precondrl.core.errors.UnknownNameError` with a "did you mean",
:class:`~precondrl.core.errors.CycleError`, :class:`~precondrl.core.errors.RuleSyntaxError` with
the owning node) that names the bad value and the fix. The checks run in the order the
constructor calls them, so the first problem of a declaration is the one reported.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np

from precondrl.core.errors import BNValidationError, CycleError, RuleSyntaxError, UnknownNameError, describe
from precondrl.core.nodes import Predicate, State, StructuralAction, Subgoal
from precondrl.core.rules import RESERVED_NAMES, Rule, parse_rule

__all__ = [
    "MAX_ACTIONS",
    "ActionLayout",
    "check_action_names",
    "check_actions",
    "check_names",
    "check_options",
    "check_rule_names",
    "is_int",
    "node_tuple",
    "parse_owned",
    "topological_subgoals",
]

MAX_ACTIONS = 1 << 20
"""Largest ``n_actions`` a BN accepts (it allocates masks and names over every action id)."""


class ActionLayout(NamedTuple):
    """How a BN splits the env's action ids (what :func:`check_actions` returns)."""

    navigation: tuple[int, ...]
    """The navigation action ids, in the declared order (default: every id that is not structural)."""
    structural_ids: tuple[int, ...]
    """The env action ids of the structural actions, sorted, each once."""
    inert: tuple[int, ...]
    """The ids that are neither navigation nor structural (masked out)."""
    structural_mask: np.ndarray
    """Over the full action space, True at the structural ids (read-only)."""


def is_int(v: Any) -> bool:
    """A Python or numpy integer, not a bool (``True`` is an int to Python, never an action id here)."""
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def node_tuple(nodes: Any, cls: type, what: str) -> tuple[Any, ...]:
    """``nodes`` as a tuple, each a ``cls``; raise naming the first that is not."""
    if isinstance(nodes, str | bytes | cls) or not isinstance(nodes, Iterable):
        raise BNValidationError(f"{what} must be a list of {cls.__name__} nodes, got {describe(nodes)}; "
                                f"write {what}=[{cls.__name__}(...), ...]")
    out = tuple(nodes)
    for i, node in enumerate(out):
        if not isinstance(node, cls):
            raise BNValidationError(f"{what}[{i}] must be a {cls.__name__}, got {type(node).__name__} {describe(node)}")
    return out


def parse_owned(rule: Any, owner: str, field: str = "rule") -> Rule:
    """parse_rule, with the node that owns the rule named in the error."""
    try:
        return parse_rule(rule)
    except RuleSyntaxError as e:
        raise RuleSyntaxError(f"{owner}: {e}" if field == "rule" else f"{owner}, {field}: {e}") from None


def _suggest(name: str, known: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(known), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def check_options(*, name: Any, memo_key: Any, cache: Any, cache_size: Any, n_actions: Any) -> None:
    """Check the constructor's scalar arguments: the name, the memo options and ``n_actions``."""
    if not isinstance(name, str):
        raise BNValidationError(f"the BN's name must be a string, got {describe(name)}")
    if memo_key is not None and not callable(memo_key):
        raise BNValidationError(f"memo_key must be a function of the observation, got {describe(memo_key)}")
    if not isinstance(cache, bool | np.bool_):
        raise BNValidationError(f"cache must be True or False, got {describe(cache)}")
    if not is_int(cache_size) or cache_size < 1:
        raise BNValidationError(f"cache_size must be a positive int (entries per memo table), got {describe(cache_size)}")
    if not is_int(n_actions) or n_actions < 1:
        raise BNValidationError(
            f"n_actions must be a positive int (the size of the env's Discrete action space), got {describe(n_actions)}")
    if n_actions > MAX_ACTIONS:
        raise BNValidationError(f"n_actions={n_actions} is too large: the BN keeps a mask over every action id, "
                                f"so it supports at most {MAX_ACTIONS} ids")


def check_action_names(action_names: Sequence[str] | None, n_actions: int) -> tuple[str, ...]:
    """The env's action names as a tuple of strings (``a0``, ``a1``, ... when None)."""
    if action_names is None:
        return tuple(f"a{i}" for i in range(n_actions))
    if isinstance(action_names, str | bytes) or not isinstance(action_names, Iterable):
        raise BNValidationError(f"action_names must be a list of {n_actions} strings, got {describe(action_names)}")
    names = tuple(action_names)
    for i, a in enumerate(names):
        if not isinstance(a, str):
            raise BNValidationError(f"action_names[{i}] must be a string, got {describe(a)}")
    return names


def check_names(states: Sequence[State], predicates: Sequence[Predicate], subgoals: Sequence[Subgoal],
                structural: Sequence[StructuralAction]) -> None:
    """Check the nodes' names, docs and fields (a predicate's parents must be declared states)."""
    _check_identifiers(states, predicates, subgoals, structural)
    for st in states:
        if not isinstance(st.source, str) or st.source not in ("obs", "env"):
            raise BNValidationError(f"state {st.name!r}: source must be 'obs' or 'env', got {describe(st.source)}")
        if not callable(st.fn):
            raise BNValidationError(f"state {st.name!r}: fn must be callable (obs -> value), got {describe(st.fn)}")
    state_names = {s.name for s in states}
    for pr in predicates:
        _check_predicate(pr, state_names)
    for g in subgoals:
        if not isinstance(g.latch, bool | np.bool_):
            raise BNValidationError(f"subgoal {g.name!r}: latch must be True or False, got {describe(g.latch)}")
    for sa in structural:
        if sa.serves is not None and not isinstance(sa.serves, str):
            raise BNValidationError(
                f"structural action {sa.name!r}: serves must be a subgoal name or None, got {describe(sa.serves)}")
    if not structural:
        raise BNValidationError("the BN declares no structural action; a BN without one gates nothing")


def _check_identifiers(states: Sequence[State], predicates: Sequence[Predicate], subgoals: Sequence[Subgoal],
                       structural: Sequence[StructuralAction]) -> None:
    """Every node's name is a unique identifier that rules can name, and its doc a string."""
    seen: dict[str, str] = {}
    for kind, nodes in (
        ("state", states),
        ("predicate", predicates),
        ("subgoal", subgoals),
        ("structural action", structural),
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


def _check_predicate(pr: Predicate, state_names: set[str]) -> None:
    """A predicate's ``fn`` is callable and its parents are a tuple of declared state names."""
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


def check_actions(n: int, action_names: Sequence[str], structural: Sequence[StructuralAction],
                  navigation: Sequence[int] | None, noop_action: int | None) -> ActionLayout:
    """Check the action ids (structural, navigation, no-op) against ``n`` and split the action space."""
    if len(action_names) != n:
        raise BNValidationError(f"action_names has {len(action_names)} entries, n_actions is {n}")
    struct_ids = _structural_ids(n, structural)
    if navigation is None:
        nav = tuple(i for i in range(n) if i not in struct_ids)
    else:
        nav = _navigation(n, navigation, struct_ids, structural)
    if not nav:
        raise BNValidationError(
            "the BN has no navigation action: the SE policy would have nothing to choose and a mask could be "
            "empty; declare at least one navigation action"
        )
    if noop_action is not None:
        if not is_int(noop_action):
            raise BNValidationError(f"noop_action {describe(noop_action)} must be an int in 0..{n - 1} or None")
        if not 0 <= noop_action < n:
            raise BNValidationError(f"noop_action {noop_action} is out of range for n_actions={n}")
        if noop_action in struct_ids:
            raise BNValidationError(f"noop_action {noop_action} is a structural action; pick an inert action")
    structural_ids = tuple(sorted(struct_ids))
    structural_mask = np.isin(np.arange(n), structural_ids)
    structural_mask.flags.writeable = False
    inert = tuple(i for i in range(n) if i not in struct_ids and i not in nav)
    return ActionLayout(nav, structural_ids, inert, structural_mask)


def _structural_ids(n: int, structural: Sequence[StructuralAction]) -> set[int]:
    """The env action ids of the structural actions, each checked to be an int in ``0..n-1`` (with a rule)."""
    struct_ids = set()
    for sa in structural:
        if sa.rule is None:
            raise BNValidationError(f"structural action {sa.name!r} has no rule; give it one, e.g. 'true'")
        if not is_int(sa.action):
            raise BNValidationError(
                f"structural action {sa.name!r}: action id {describe(sa.action)} must be an int in 0..{n - 1}")
        if not 0 <= sa.action < n:
            raise BNValidationError(
                f"structural action {sa.name!r}: action id {sa.action!r} is out of range for n_actions={n}"
            )
        struct_ids.add(int(sa.action))
    return struct_ids


def _navigation(n: int, navigation: Any, struct_ids: set[int], structural: Sequence[StructuralAction]) -> tuple[int, ...]:
    """The declared navigation ids as ints, each in range, none structural, none twice."""
    if isinstance(navigation, str | bytes) or not isinstance(navigation, Iterable):
        raise BNValidationError(f"navigation must be a list of action ids, got {describe(navigation)}")
    raw = tuple(navigation)
    for a in raw:
        if not is_int(a):
            raise BNValidationError(f"navigation action {describe(a)} must be an int in 0..{n - 1}")
    nav = tuple(int(a) for a in raw)
    for a in nav:
        if not 0 <= a < n:
            raise BNValidationError(f"navigation action {a} is out of range for n_actions={n}")
        if a in struct_ids:
            names = [sa.name for sa in structural if sa.action == a]
            raise BNValidationError(
                f"action {a} is declared both navigation and structural ({', '.join(names)}); "
                "remove it from one of them"
            )
    if len(set(nav)) != len(nav):
        raise BNValidationError(f"navigation lists an action twice: {list(nav)}")
    return nav


def check_rule_names(*, predicate_names: Sequence[str], subgoal_names: Sequence[str], subgoals: Sequence[Subgoal],
                     subgoal_rules: Sequence[Rule], structural: Sequence[StructuralAction], rules: Sequence[Rule],
                     fire_rules: Sequence[Rule | None], effect_rules: Sequence[Rule | None]) -> None:
    """Every name a rule, ``fire_when``, ``effect`` or ``serves`` mentions is a declared predicate or subgoal."""
    preds, subs = set(predicate_names), set(subgoal_names)
    known = preds | subs
    for g, rule in zip(subgoals, subgoal_rules, strict=True):
        for n in rule.names():
            if n not in known:
                raise UnknownNameError(
                    f"subgoal {g.name!r}: rule {str(rule)!r} names {n!r}, which is neither a predicate nor a "
                    f"subgoal{_suggest(n, known)}"
                )
    for sa, rule, fire, effect in zip(structural, rules, fire_rules, effect_rules, strict=True):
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


def topological_subgoals(subgoal_names: Sequence[str], subgoal_rules: Sequence[Rule]) -> tuple[int, ...]:
    """The subgoal indices in an order where each comes after the subgoals its rule reads.

    Raises:
        CycleError: the subgoals' rules form a cycle (named in the message).
    """
    idx = {n: i for i, n in enumerate(subgoal_names)}
    deps = [sorted(idx[n] for n in r.names() if n in idx) for r in subgoal_rules]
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
                    "subgoals form a cycle: " + " -> ".join(subgoal_names[j] for j in cyc)
                    + "; a subgoal may depend only on predicates and subgoals that do not depend on it"
                )
            elif state[d] == 0:
                state[d] = 1
                path.append(d)
                todo.append(iter(deps[d]))
    return tuple(order)

