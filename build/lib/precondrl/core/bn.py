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

The BN is built from the nodes of :mod:`precondrl.core.nodes`, validated by
:mod:`precondrl.core.spec`, evaluated by the methods of :class:`~precondrl.core.evaluator.Evaluator`
(its base class) and explained by :mod:`precondrl.core.explain`; every name they export that a
user needs is re-exported here.
"""

from __future__ import annotations

import copy
import operator
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np

from precondrl.core.errors import BNValidationError, check_discrete_action
from precondrl.core.evaluator import Evaluator
from precondrl.core.explain import Explanation, explain
from precondrl.core.memo import DEFAULT_SIZE, EvalCache
from precondrl.core.nodes import (
    BatchEvaluation,
    Evaluation,
    Predicate,
    State,
    StructuralAction,
    Subgoal,
    SubgoalTracker,
)
from precondrl.core.spec import (
    MAX_ACTIONS,
    check_action_names,
    check_actions,
    check_names,
    check_options,
    check_rule_names,
    node_tuple,
    parse_owned,
    topological_subgoals,
)

__all__ = [
    "MAX_ACTIONS",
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


def _no_parents(parts: Any) -> tuple[()]:
    """The memo key of a predicate without parent states (a constant)."""
    return ()


class PreconditionBN(Evaluator):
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
        check_options(name=name, memo_key=memo_key, cache=cache, cache_size=cache_size, n_actions=n_actions)
        self.name = name
        self._memo_key = memo_key
        self.n_actions = int(n_actions)
        self.states = node_tuple(states, State, "states")
        self.predicates = node_tuple(predicates, Predicate, "predicates")
        self.subgoals = node_tuple(subgoals, Subgoal, "subgoals")
        self.structural = node_tuple(structural, StructuralAction, "structural")
        self.action_names: tuple[str, ...] = check_action_names(action_names, self.n_actions)
        check_names(self.states, self.predicates, self.subgoals, self.structural)
        layout = check_actions(self.n_actions, self.action_names, self.structural, navigation, noop_action)
        self.navigation: tuple[int, ...] = layout.navigation
        self.structural_ids: tuple[int, ...] = layout.structural_ids
        self.inert: tuple[int, ...] = layout.inert
        self.structural_mask = layout.structural_mask  # over the full action space
        self.noop_action = noop_action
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
        self.subgoal_rules = tuple(parse_owned(g.rule, f"subgoal {g.name!r}") for g in self.subgoals)
        self.rules = tuple(parse_owned(sa.rule, f"structural action {sa.name!r}") for sa in self.structural)
        self.fire_rules = tuple(
            None if sa.fire_when is None else parse_owned(sa.fire_when, f"structural action {sa.name!r}", "fire_when")
            for sa in self.structural)
        self.effect_rules = tuple(
            None if sa.effect is None else parse_owned(sa.effect, f"structural action {sa.name!r}", "effect")
            for sa in self.structural)
        check_rule_names(predicate_names=self.predicate_names, subgoal_names=self.subgoal_names, subgoals=self.subgoals,
                         subgoal_rules=self.subgoal_rules, structural=self.structural, rules=self.rules,
                         fire_rules=self.fire_rules, effect_rules=self.effect_rules)
        self._subgoal_order = topological_subgoals(self.subgoal_names, self.subgoal_rules)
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
        return explain(self, action, obs, env=env, tracker=tracker)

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
