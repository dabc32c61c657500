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

from typing import Any, Literal, SupportsFloat

import gymnasium as gym
import numpy as np

from precondrl.core.bn import Evaluation, PreconditionBN
from precondrl.core.errors import ActionSpaceMismatchError, BNValidationError, check_discrete_action
from precondrl.core.trace import EpisodeCounts, TraceEvent, Tracer
from precondrl.placements.gate import Decision, Gate

__all__ = ["INFO_KEY", "MASK_KEY", "Enforcer", "Observer", "PreconditionFeatures", "Verifier", "verifier_masks"]

INFO_KEY = "precond"
MASK_KEY = "action_mask"


class _Node:
    """What a wrapper caches per BN state (``Evaluation.key``, predicates and subgoals).

    The tracker's latches after an evaluation are its latched subgoals, so they too are a
    function of the node; with the BN's ``memo_key`` (which determines every state), the next
    node is a function of this node and the next observation's key: ``next`` memoises it.
    (A slotted class: its attributes are read on every step.)
    """

    __slots__ = ("ev", "mask", "info", "decisions", "next", "latched", "latch_key")

    def __init__(self, ev: Evaluation, info: dict[str, Any], latched: np.ndarray, latch_key: bytes) -> None:
        self.ev = ev
        self.mask: np.ndarray = ev.action_mask  # info["action_mask"]
        self.info = info  # info["precond"] of a step without an event (shared, never mutated)
        # policy action -> (executed env action, the decision if it is an event, else None)
        self.decisions: dict[int, tuple[int, Decision | None]] = {}
        self.next: dict[Any, _Node] = {}  # memo key of the next observation -> next node
        self.latched = latched  # the tracker after this evaluation
        self.latch_key = latch_key


def _no_memo_key(obs: Any) -> None:
    """Stands in for a BN without ``memo_key``: transitions are never memoised, every step evaluates."""
    return None


class Observer(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Evaluate the BN every step and trace structural firings, without changing any action.

    Args:
        env: an env with ``Discrete(bn.n_actions)`` actions.
        bn: the precondition BN.
        tracer: receives every :class:`TraceEvent` (e.g. a ``JsonlTracer``).

    Under this wrapper an illegal structural action runs; it is traced as ``"illegal"``.
    """

    placement = "observe"

    def __init__(self, env: gym.Env[Any, Any], bn: PreconditionBN, *, tracer: Tracer | None = None) -> None:
        # references, not copies: the BN and the tracer are shared objects (the first record wins,
        # so subclasses record their own arguments before calling this)
        gym.utils.RecordConstructorArgs.__init__(self, bn=bn, tracer=tracer, _disable_deepcopy=True)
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
        self._node: _Node | None = None
        self._nodes: dict[int, _Node] = {}
        self._memo_key = bn.memo_key or _no_memo_key
        self._n_transitions = 0
        self._step = 0
        self._episode = -1
        self._reset_seed: int | None = None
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
        obs, info = self.env.reset(seed=seed, options=options)
        self._reset_seed = seed
        self._tracker.reset()
        self._step = 0
        self._episode += 1
        self.episode_counts = EpisodeCounts()
        node = self._node = self._node_of(self.bn.evaluate(obs, env=self.env, tracker=self._tracker))
        info[MASK_KEY], info[INFO_KEY] = node.mask, node.info
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        # The hot path is kept short on purpose (the BN's overhead is a measured target): a step
        # seen before costs one lookup for the decision, the memo key and one lookup for the next node.
        node = self._node
        if node is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        try:  # a valid action seen before in this BN state; hash-equal keys (1, 1.0, np.int64(1)) map alike
            hit = node.decisions.get(action)
        except TypeError:  # unhashable (e.g. a 0-d array): validated below
            hit = None
        executed, d = hit or self._decision(action, node)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        # (events are rare: the proposal is mapped again rather than memoised with the decision)
        event = None if d is None else self._record(self.policy_to_env(action), d, node.ev)
        self._step += 1
        mk = self._memo_key(obs)
        node = node.next.get(mk) or self._transition(node, obs, mk)
        self._node = node
        if event is None:
            info[MASK_KEY], info[INFO_KEY] = node.mask, node.info
        else:
            info[MASK_KEY] = node.mask
            info[INFO_KEY] = {**node.info, "event": event}
        if terminated or truncated:
            info[INFO_KEY] = {**info[INFO_KEY], "episode": dict(self.episode_counts)}
        return obs, reward, terminated, truncated, info

    def _transition(self, node: _Node, obs: Any, mk: Any) -> _Node:
        """Evaluate ``obs`` after ``node`` (the BN's own memo usually hits) and memoise the step."""
        tracker = self._tracker
        tracker.latched, tracker.key = node.latched, node.latch_key  # as it was after node's evaluation
        nxt = self._node_of(self.bn.evaluate(obs, env=self.env, tracker=tracker))
        if mk is not None and self._n_transitions < 262144:
            node.next[mk] = nxt
            self._n_transitions += 1
        return nxt

    def _node_of(self, ev: Evaluation) -> _Node:
        """This wrapper's node for the BN state of ``ev`` (created on first sight, after evaluating ``ev``)."""
        node = self._nodes.get(ev.key)
        if node is None:
            tracker = self._tracker
            node = _Node(ev, {"active_subgoal": ev.active_subgoal_name, "event": None, "placement": self.placement},
                         tracker.latched, tracker.key)
            if len(self._nodes) < 65536:
                self._nodes[ev.key] = node
        return node

    def _decision(self, action: Any, node: _Node) -> tuple[int, Decision | None]:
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
        })
        if self.tracer is not None:
            self.tracer.record(event)
        return event


class Verifier(Observer):
    """SV: block illegal structural actions and auto-fire a unique legal one (inference only).

    Wrap the env of an already-trained, BN-unaware policy for evaluation. With two or more legal
    structural actions nothing is auto-fired and the trace records ``"ambiguous"``.

    A blocked proposal is replaced by ``bn.noop_action``. A policy that can take a mask should get
    :func:`verifier_masks` (precondrl's agents take ``masks=kept, fallback=fallback``; a
    MaskablePPO-style ``predict`` can take ``action_masks()``, which ``as_policy`` passes): it then
    never proposes an illegal structural action and falls back to its own best action that fires
    nothing structural. Without the mask a memoryless policy facing the same observation may
    re-propose the blocked action again and again (the no-op leaves the state unchanged); the
    trace's ``blocked`` count shows it.

    ``autofire=False`` only blocks (classic shielding); ``autofire="on_block"`` fires the unique
    legal candidate only in place of a blocked structural proposal. Auto-firing on a navigation
    step (the paper's SV, the default) can strand a BN-unaware memoryless policy: an action
    legal in many places, like dropping a key, fired where the policy never would, leaves it
    facing a state it never learned (on ObstructedMaze it then wants the key back, which the BN
    forbids once the door is open). The verifier therefore auto-fires an action only where its
    ``fire_when`` condition (if the BN gives one) holds too; see benchmarks/README.md.

    Raises:
        BNValidationError: the BN has no ``noop_action`` to replace a blocked action with.
    """

    placement = "sv"

    def __init__(self, env: gym.Env[Any, Any], bn: PreconditionBN, *, tracer: Tracer | None = None,
                 autofire: bool | Literal["on_block"] = True) -> None:
        if bn.noop_action is None:
            raise BNValidationError(
                f"SV on a single-action env replaces a blocked structural action by a no-op, but BN {bn.name!r} "
                "declares no noop_action; pass noop_action= to PreconditionBN"
            )
        gym.utils.RecordConstructorArgs.__init__(self, bn=bn, tracer=tracer, autofire=autofire, _disable_deepcopy=True)
        super().__init__(env, bn, tracer=tracer)
        self._gate = Gate(bn, on_ambiguous="skip", autofire=autofire, fire_when=True)

    def decide(self, proposed: int, ev: Evaluation) -> Decision:
        return self._gate.decide(proposed, ev)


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
    ``action_masks()`` still reports legality over the env's full action space.
    """

    placement = "se"

    def __init__(
        self,
        env: gym.Env[Any, Any],
        bn: PreconditionBN,
        *,
        tracer: Tracer | None = None,
        on_ambiguous: Literal["skip", "first"] = "first",
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, bn=bn, tracer=tracer, on_ambiguous=on_ambiguous,
                                                 _disable_deepcopy=True)
        super().__init__(env, bn, tracer=tracer)
        self._gate = Gate(bn, on_ambiguous=on_ambiguous)
        self._nav = bn.navigation
        self.action_space = gym.spaces.Discrete(len(self._nav))
        self._hint = f" (SE's policy picks a navigation index for env actions {list(self._nav)}; the BN fires the rest)"

    def policy_to_env(self, action: Any) -> int:
        return self._nav[check_discrete_action(action, len(self._nav), "SE navigation index", self._hint)]

    def decide(self, proposed: int, ev: Evaluation) -> Decision:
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
        ev: Evaluation = self.env.get_wrapper_attr("evaluation")
        g = self._eye[ev.active_subgoal]
        feat = np.concatenate([ev.features, g]) if self.include == "all" else g
        if self._dict:
            return {**observation, "precond": feat}
        return {"obs": observation, "precond": feat}
