"""Gymnasium wrappers for the three placements (paper section 3.2).

* :class:`Verifier` (SV): inference-time gate over the env's full action space.
* :class:`Enforcer` (SE): the same gate during training too; the policy's action space is A_nav.
* :class:`Observer`: evaluates and traces the BN without gating (used by SL and the baseline,
  so that every placement reports the same counters).
* :class:`PreconditionFeatures`: adds phi(s), sigma(s) and g* to the observation.

All of them evaluate the BN once per step, expose ``action_masks()`` (the sb3-contrib
MaskablePPO protocol) and put the mask in ``info["action_mask"]`` and the BN's view of the step
in ``info["precond"]``.

Example:
    >>> import gymnasium as gym
    >>> from precondrl.domains.obstructed_maze import make_bn  # doctest: +SKIP
    >>> env = Enforcer(gym.make("MiniGrid-ObstructedMaze-1Dlh-v0"), make_bn())  # doctest: +SKIP
    >>> env.action_space  # doctest: +SKIP
    Discrete(3)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, SupportsFloat

import gymnasium as gym
import numpy as np

from precondrl.core.bn import Evaluation, PreconditionBN
from precondrl.core.errors import ActionSpaceMismatchError, BNValidationError, InvalidActionError, check_discrete_action
from precondrl.core.trace import EpisodeCounts, TraceEvent, Tracer
from precondrl.placements.gate import CHOOSE_FALLBACK, Decision, Gate
from precondrl.placements.transitions import Node, TransitionMemo

__all__ = ["INFO_KEY", "MASK_KEY", "Enforcer", "Fallback", "Observer", "PreconditionFeatures", "Verifier", "policy_fallback",
           "verifier_masks"]

INFO_KEY = "precond"
MASK_KEY = "action_mask"


_ID_TYPES = frozenset({int, np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64})
"""Action types whose memoised decision is looked up directly (hashing equal to an id means being that id)."""


class Observer(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Evaluate the BN every step and trace structural firings, without changing any action.

    Args:
        env: an env with ``Discrete(bn.n_actions)`` actions.
        bn: the precondition BN.
        tracer: receives every :class:`TraceEvent` (e.g. a ``JsonlTracer``).
        memoize: True (default): remember the BN state of each (state, next observation key) pair
            and the decision per (state, action) (:class:`~precondrl.placements.transitions.TransitionMemo`);
            False: evaluate the BN and decide again at every step.

    Under this wrapper an illegal structural action runs; it is traced as ``"illegal"``.
    """

    placement = "observe"

    def __init__(self, env: gym.Env[Any, Any], bn: PreconditionBN, *, tracer: Tracer | None = None,
                 memoize: bool = True) -> None:
        # references, not copies: the BN and the tracer are shared objects (the first record wins,
        # so subclasses record their own arguments before calling this)
        gym.utils.RecordConstructorArgs.__init__(self, bn=bn, tracer=tracer, memoize=memoize, _disable_deepcopy=True)
        gym.Wrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, gym.spaces.Discrete) or int(space.n) != bn.n_actions:
            raise ActionSpaceMismatchError(
                f"{type(self).__name__}: the env's action space is {space}, but BN {bn.name!r} is declared for "
                f"Discrete({bn.n_actions}); wrap the env the BN was written for (or fix n_actions)"
            )
        if int(getattr(space, "start", 0)) != 0:
            raise ActionSpaceMismatchError(f"{type(self).__name__}: Discrete spaces with start != 0 are not supported ({space})")
        self.bn = bn
        self.tracer = tracer
        self._rule_text = {sa.name: str(r) for sa, r in zip(bn.structural, bn.rules, strict=True)}  # for traces
        self._rules_cache: dict[Decision, dict[str, str]] = {}  # the rules a decision concerns
        self._tracker = bn.new_tracker()
        self._node: Node | None = None
        self.memo = TransitionMemo(bn, enabled=memoize)
        self._memo_key = self.memo.key  # read on every step
        self._step = 0
        self._episode = -1
        self._reset_seed: int | None = None
        self.env_index: int | None = None  # this env's index in a vector env (MaskedVectorEnv sets it), for traces
        self.episode_counts = EpisodeCounts()

    # -- public state
    @property
    def evaluation(self) -> Evaluation:
        """The BN's evaluation of the current observation."""
        if self._node is None:
            raise gym.error.ResetNeeded("call reset() before reading the BN evaluation")
        return self._node.ev

    def action_masks(self) -> np.ndarray:
        """Legal env actions now (navigation always, structural iff its rule holds, inert never).

        A fresh writable copy (consumers such as sb3-contrib turn it into a tensor); the cached
        read-only array is ``info["action_mask"]``.
        """
        return self.evaluation.action_mask.copy()

    # -- hooks for subclasses (their results are memoised per BN state and policy action, see step)
    memoize_decisions = True
    """False when :meth:`decide` reads more than the evaluation's predicate/subgoal state."""

    def policy_to_env(self, action: Any) -> int:
        """Map the policy's action to an env action id (identity here); raise on an invalid one."""
        return self.bn.check_action(action)

    def decide(self, proposed: int, ev: Evaluation) -> Decision:
        """The executed action and what happened; the Observer never changes the action."""
        if proposed in self.bn.structural_ids:
            same = [(sa.name, bool(ok)) for sa, ok in zip(self.bn.structural, ev.legal, strict=True) if sa.action == proposed]
            legal = tuple(n for n, ok in same if ok)
            if legal:  # the rule(s) that allowed it
                return Decision(proposed, "fired", legal, True)
            return Decision(proposed, "illegal", tuple(n for n, _ in same), False)
        return Decision(proposed, None, (), None)

    # -- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the env, re-seed the BN, forget the latches and evaluate the first observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._reset_seed = seed
        self.bn.reseed(seed)
        self._tracker.reset()
        self._step = 0
        self._episode += 1
        self.episode_counts = EpisodeCounts()
        node = self._node = self._node_of(self.bn.evaluate(obs, env=self.env, tracker=self._tracker))
        info[MASK_KEY], info[INFO_KEY] = node.mask.copy(), node.info.copy()
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Decide ``action`` in the current BN state, step the env and evaluate its next observation."""
        # The hot path is kept short on purpose (the BN's overhead is a measured target): a step
        # seen before costs one lookup for the decision, the memo key and one lookup for the next node.
        node = self._node
        if node is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        # an integer action seen before in this BN state; anything else (floats, 0-d arrays, a complex
        # 1+0j that hashes like 1) is validated by _decision first
        hit = node.decisions.get(action) if type(action) in _ID_TYPES else None
        executed, d = hit or self._decision(action, node)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        # (events are rare: the proposal is mapped again rather than memoised with the decision)
        event = None if d is None else self._record(self.policy_to_env(action), d, node.ev)
        self._step += 1
        mk = self._memo_key(obs)
        node = node.next.get(mk) or self._transition(node, obs, mk)
        self._node = node
        # fresh containers every step (a caller may keep or edit what it is given); their contents are immutable
        if event is None:
            info[MASK_KEY], info[INFO_KEY] = node.mask.copy(), node.info.copy()
        else:
            info[MASK_KEY] = node.mask.copy()
            info[INFO_KEY] = {**node.info, "event": event}
        if terminated or truncated:
            info[INFO_KEY]["episode"] = dict(self.episode_counts)
        return obs, reward, terminated, truncated, info

    def _transition(self, node: Node, obs: Any, mk: Any) -> Node:
        """Evaluate ``obs`` after ``node`` (the BN's own memo usually hits) and memoise the step."""
        tracker = self._tracker
        tracker.latched, tracker.key = node.latched, node.latch_key  # as it was after node's evaluation
        nxt = self._node_of(self.bn.evaluate(obs, env=self.env, tracker=tracker))
        self.memo.link(node, mk, nxt)
        return nxt

    def _node_of(self, ev: Evaluation) -> Node:
        """This wrapper's node for the BN state of ``ev`` (created on first sight, after evaluating ``ev``)."""
        return self.memo.node_of(ev, self.placement, self._tracker.latched, self._tracker.key)

    def _decision(self, action: Any, node: Node) -> tuple[int, Decision | None]:
        """Validate a policy action, decide it in ``node``'s state and memoise the decision."""
        proposed = self.policy_to_env(action)
        d = self.decide(proposed, node.ev)
        out = (d.executed, None if d.kind is None else d)
        if self.memoize_decisions:
            node.decisions[int(action)] = out  # validated above
        return out

    def _record(self, proposed: int, d: Decision, ev: Evaluation) -> TraceEvent:
        counts = self.episode_counts
        counts[d.kind] += 1  # type: ignore[index]
        if d.blocked and d.kind != "blocked":
            counts["blocked"] += 1
        rules = self._rules_cache.get(d)
        if rules is None:
            concerned = set(d.structural) | set(d.blocked)
            rules = self._rules_cache[d] = {name: text for name, text in self._rule_text.items() if name in concerned}
        event = TraceEvent._from_fields({
            "step": self._step,
            "episode": self._episode,
            "placement": self.placement,
            "kind": d.kind or "",
            "policy_action": proposed,
            "executed_action": d.executed,
            "structural": d.structural,
            "legal": d.legal,
            "rules": dict(rules),
            "values": ev.values(),
            "active_subgoal": ev.active_subgoal_name,
            "blocked": d.blocked,
            "reset_seed": self._reset_seed,
            "env_index": self.env_index,
        })
        if self.tracer is not None:
            self.tracer.record(event)
        return event


Fallback = Callable[[Any, Evaluation, int], int]
"""``fallback(obs, evaluation, proposed) -> action``: what SV runs in place of a blocked proposal."""


class Verifier(Observer):
    """SV: block illegal structural actions and auto-fire a unique legal one (inference only).

    Wrap the env of an already-trained, BN-unaware policy for evaluation. With two or more legal
    structural actions nothing is auto-fired and the trace records ``"ambiguous"``.

    What runs in place of a blocked proposal (``fallback``):

    * ``"auto"`` (default): the BN's ``noop_action`` if it declares one, else ``"random"``;
    * ``"noop"``: the BN's ``noop_action`` (a BN without one raises :class:`BNValidationError`);
    * ``"random"``: a uniformly drawn navigation action, from a generator seeded by ``seed`` and
      re-seeded by every ``reset(seed=...)`` (same seed, same trajectory);
    * an ``int``: that action id, which must fire nothing structural;
    * a callable ``fallback(obs, evaluation, proposed) -> action`` (``obs`` as this wrapper sees it),
      e.g. :func:`policy_fallback` for the policy's own best action that fires nothing structural.
      Its answer is checked every step (:class:`InvalidActionError` if it is structural).

    A policy that can take a mask does better still with :func:`verifier_masks` (precondrl's
    agents take ``masks=kept, fallback=fallback``; a MaskablePPO-style ``predict`` can take
    ``action_masks()``): it then never proposes an illegal structural action and falls back to its
    own best action that fires nothing structural, so the wrapper never blocks. Without the mask a
    memoryless policy facing the same observation may re-propose the blocked action again and
    again (a no-op leaves the state unchanged); the trace's ``blocked`` count shows it.

    ``autofire=False`` only blocks (classic shielding); ``autofire="on_block"`` fires the unique
    legal candidate only in place of a blocked structural proposal. Auto-firing on a navigation
    step (the paper's SV, the default) can strand a BN-unaware memoryless policy: an action
    legal in many places, like dropping a key, fired where the policy never would, leaves it
    facing a state it never learned (on ObstructedMaze it then wants the key back, which the BN
    forbids once the door is open). The verifier therefore auto-fires an action only where its
    ``fire_when`` condition (if the BN gives one) holds too; see benchmarks/README.md.

    ``memoize`` is :class:`Observer`'s.

    Raises:
        BNValidationError: ``fallback="noop"`` on a BN without ``noop_action``, an int fallback that
            is structural or out of range, or an unknown fallback value.
    """

    placement = "sv"

    def __init__(self, env: gym.Env[Any, Any], bn: PreconditionBN, *, tracer: Tracer | None = None,
                 autofire: bool | Literal["on_block"] = True,
                 fallback: Literal["auto", "noop", "random"] | int | Fallback = "auto", seed: int | None = None,
                 memoize: bool = True) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, bn=bn, tracer=tracer, autofire=autofire, fallback=fallback,
                                                 seed=seed, memoize=memoize, _disable_deepcopy=True)
        self._fallback_action, dynamic = _resolve_fallback(bn, fallback)
        super().__init__(env, bn, tracer=tracer, memoize=memoize)
        self._gate = Gate(bn, on_ambiguous="skip", autofire=autofire, fire_when=True)
        self.memoize_decisions = not dynamic  # a drawn or policy-chosen fallback is decided afresh every step
        self._dynamic_fallback = fallback if callable(fallback) else None
        self._rng = np.random.default_rng(seed)
        self._obs: Any = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """:meth:`Observer.reset`; a seed also re-seeds the ``"random"`` fallback."""
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,)))  # apart from the env's
        obs, info = super().reset(seed=seed, options=options)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """:meth:`Observer.step`, keeping the observation for a callable fallback."""
        out = super().step(action)
        self._obs = out[0]
        return out

    def decide(self, proposed: int, ev: Evaluation) -> Decision:
        """The gate's decision, with the fallback action in place of a block on a BN without ``noop_action``."""
        d = self._gate.decide(proposed, ev)
        if d.executed != CHOOSE_FALLBACK:
            return d
        if self._dynamic_fallback is not None:
            chosen = self._dynamic_fallback(self._obs, ev, proposed)
            a = check_discrete_action(chosen, self.bn.n_actions, "Verifier fallback action")
            if self.bn.structural_mask[a]:
                raise InvalidActionError(f"the Verifier's fallback returned {chosen!r}, a structural action; it must "
                                         f"return one that fires nothing structural (navigation {list(self.bn.navigation)}"
                                         f" or inert {list(self.bn.inert)})")
        elif self._fallback_action is None:  # "random"
            a = self.bn.navigation[int(self._rng.integers(len(self.bn.navigation)))]
        else:
            a = self._fallback_action
        return d._replace(executed=a)


def _resolve_fallback(bn: PreconditionBN, fallback: Any) -> tuple[int | None, bool]:
    """(the static action in place of a block, or None for a drawn one; whether it is chosen per step)."""
    if callable(fallback):
        return None, True
    if fallback == "auto":
        return bn.noop_action, bn.noop_action is None
    if fallback == "noop":
        if bn.noop_action is None:
            raise BNValidationError(
                f"Verifier(fallback='noop') replaces a blocked structural action by a no-op, but BN {bn.name!r} declares "
                "no noop_action; pass noop_action= to PreconditionBN, or use fallback='random', an action id or a "
                "callable (e.g. policy_fallback(scores))")
        return bn.noop_action, False
    if fallback == "random":
        return None, True
    if isinstance(fallback, int | np.integer) and not isinstance(fallback, bool):
        a = int(fallback)
        if not 0 <= a < bn.n_actions or bn.structural_mask[a]:
            raise BNValidationError(
                f"Verifier fallback {fallback!r} must be an action id in 0..{bn.n_actions - 1} that fires nothing "
                f"structural (navigation {list(bn.navigation)} or inert {list(bn.inert)})")
        return a, False
    raise BNValidationError(f"Verifier fallback must be 'auto', 'noop', 'random', an action id or a callable "
                            f"(obs, evaluation, proposed) -> action; got {fallback!r}")


def policy_fallback(scores: Callable[[Any], Any]) -> Fallback:
    """A :class:`Verifier` fallback: the policy's best action among those that fire nothing structural.

    Args:
        scores: ``obs -> scores`` over the env's actions (logits, Q-values or probabilities; higher is
            better), called with the observation the Verifier sees.

    Example:
        >>> from precondrl import PreconditionBN, Predicate, State, StructuralAction
        >>> bn = PreconditionBN(n_actions=3, states=[State("x", lambda o: o[..., 0])],
        ...     predicates=[Predicate("near", ("x",), lambda x: x < 1.0)],
        ...     structural=[StructuralAction("grab", 2, "near")])  # no noop_action
        >>> pick = policy_fallback(lambda obs: np.array([0.1, 0.7, 0.9]))  # the policy prefers grab, then 1
        >>> pick(np.array([5.0]), bn.evaluate(np.array([5.0])), 2)
        1
    """

    def fallback(obs: Any, ev: Evaluation, proposed: int) -> int:
        s = np.asarray(scores(obs), dtype=float).reshape(-1)
        bn = ev.bn
        if s.shape != (bn.n_actions,):
            raise InvalidActionError(f"policy_fallback: scores(obs) has shape {s.shape}, expected ({bn.n_actions},), one "
                                     "score per env action")
        return int(np.flatnonzero(~bn.structural_mask)[np.argmax(s[~bn.structural_mask])])

    return fallback


def verifier_masks(bn: PreconditionBN, action_masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a policy under SV keeps and what it falls back to, from its env's ``action_masks()``.

    Returns ``(kept, fallback)``, both shaped like ``action_masks`` (one row per env): a proposal
    in ``kept`` (navigation, inert, a legal structural action) passes the verifier unchanged; one
    outside it (an illegal structural action) would be blocked, so the policy takes its own best
    action in ``fallback`` instead, the actions that fire nothing structural (the paper's
    "a_struct = empty"). Never another structural action the policy did not choose. Pass both to
    :meth:`precondrl.agents.ppo_rnd.PPORND.act` (``masks=kept, fallback=fallback``).

    Example:
        >>> from precondrl import PreconditionBN, Predicate, State, StructuralAction
        >>> bn = PreconditionBN(n_actions=4, navigation=(0, 1),  # 2 = grab (structural), 3 = inert
        ...     states=[State("x", lambda obs: obs[..., 0])],
        ...     predicates=[Predicate("near", ("x",), lambda x: x < 1.0)],
        ...     structural=[StructuralAction("grab", 2, "near")])
        >>> kept, fallback = verifier_masks(bn, bn.action_mask(np.array([5.0]))[None])  # grab illegal
        >>> kept.tolist(), fallback.tolist()
        ([[True, True, False, True]], [[True, True, False, True]])
    """
    free = np.broadcast_to(~bn.structural_mask, np.shape(action_masks))
    return np.asarray(action_masks, dtype=bool) | free, free


class Enforcer(Observer):
    """SE: the policy chooses only navigation; the BN fires structural actions by itself.

    The action space becomes ``Discrete(len(bn.navigation))``: policy action ``i`` is env action
    ``bn.navigation[i]``. When a legal structural action is consistent with g*, it replaces that
    step's navigation action (several: the first in declaration order, traced as auto-fired).
    Training stores the policy's own navigation action; the firing is the env's dynamics.
    ``action_masks()`` still reports legality over the env's full action space. ``memoize`` is
    :class:`Observer`'s.
    """

    placement = "se"

    def __init__(
        self,
        env: gym.Env[Any, Any],
        bn: PreconditionBN,
        *,
        tracer: Tracer | None = None,
        on_ambiguous: Literal["skip", "first"] = "first",
        memoize: bool = True,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, bn=bn, tracer=tracer, on_ambiguous=on_ambiguous,
                                                 memoize=memoize, _disable_deepcopy=True)
        super().__init__(env, bn, tracer=tracer, memoize=memoize)
        self._gate = Gate(bn, on_ambiguous=on_ambiguous)
        self._nav = bn.navigation
        self.action_space = gym.spaces.Discrete(len(self._nav))
        self._hint = f" (SE's policy picks a navigation index for env actions {list(self._nav)}; the BN fires the rest)"

    def policy_to_env(self, action: Any) -> int:
        """The env action of navigation index ``action``; raise on an invalid one."""
        return self._nav[check_discrete_action(action, len(self._nav), "SE navigation index", self._hint)]

    def decide(self, proposed: int, ev: Evaluation) -> Decision:
        """The gate's decision (a legal structural action consistent with g* fires)."""
        return self._gate.decide(proposed, ev)


class PreconditionFeatures(gym.ObservationWrapper[Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Add the BN's view to the observation, read from the inner placement wrapper (no re-evaluation).

    Dict observations get a key ``"precond"``; others become ``{"obs": obs, "precond": ...}``.

    Args:
        env: an env wrapped (somewhere inside) by an :class:`Observer`, :class:`Verifier` or :class:`Enforcer`.
        include: ``"all"``: concat(phi, sigma, onehot(g*)) (SL); ``"subgoal"``: onehot(g*) only
            (the g* that SV/SE hand to pi_theta).
    """

    def __init__(self, env: gym.Env[Any, Any], include: Literal["all", "subgoal"] = "all") -> None:
        gym.utils.RecordConstructorArgs.__init__(self, include=include)
        gym.ObservationWrapper.__init__(self, env)
        try:
            self._bn: PreconditionBN = env.get_wrapper_attr("bn")
        except AttributeError:
            raise BNValidationError(
                "PreconditionFeatures needs an Observer, Verifier or Enforcer inside it; wrap with one of those first"
            ) from None
        if include not in ("all", "subgoal"):
            raise ValueError(f"include must be 'all' or 'subgoal', got {include!r}")
        self.include = include
        m = self._bn.n_subgoals
        dim = m + 1 + (self._bn.feature_dim if include == "all" else 0)
        self._eye = np.eye(m + 1, dtype=np.float32)
        feat = gym.spaces.Box(0.0, 1.0, shape=(dim,), dtype=np.float32)
        inner = env.observation_space
        self._dict = isinstance(inner, gym.spaces.Dict)
        if isinstance(inner, gym.spaces.Dict):
            self.observation_space = gym.spaces.Dict({**inner.spaces, "precond": feat})
        else:
            self.observation_space = gym.spaces.Dict({"obs": inner, "precond": feat})

    def observation(self, observation: Any) -> Any:
        """``observation`` with the BN's features under ``"precond"``."""
        ev: Evaluation = self.env.get_wrapper_attr("evaluation")
        g = self._eye[ev.active_subgoal].copy()  # not a view of the shared one-hot table
        feat = np.concatenate([ev.features, g]) if self.include == "all" else g
        if self._dict:
            return {**observation, "precond": feat}
        return {"obs": observation, "precond": feat}
