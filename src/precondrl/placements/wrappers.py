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
        self._tracker = bn.new_tracker()
        self._ev: Evaluation | None = None
        self._step = 0
        self._episode = -1
        self._reset_seed: int | None = None
        self.episode_counts = EpisodeCounts()
        self._info_cache: dict[int, tuple[np.ndarray, dict[str, Any]]] = {}

    # -- public state
    @property
    def evaluation(self) -> Evaluation:
        """The BN's evaluation of the current observation."""
        if self._ev is None:
            raise gym.error.ResetNeeded("call reset() before reading the BN evaluation")
        return self._ev

    def action_masks(self) -> np.ndarray:
        """Legal env actions now (navigation always, structural iff its rule holds, inert never).

        A fresh writable copy (consumers such as sb3-contrib turn it into a tensor); the cached
        read-only array is ``info["action_mask"]``.
        """
        return self.evaluation.action_mask.copy()

    # -- hooks for subclasses
    def policy_to_env(self, action: Any) -> int:
        """Map the policy's action to an env action id (identity here)."""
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
        self._ev = self.bn.evaluate(obs, env=self.env, tracker=self._tracker)
        self._fill_info(info, None)
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        ev = self._ev
        if ev is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        proposed = self.policy_to_env(action)
        d = self.decide(proposed, ev)
        obs, reward, terminated, truncated, info = self.env.step(d.executed)
        event = None
        if d.kind is not None:
            event = self._record(proposed, d, ev)
        self._step += 1
        self._ev = self.bn.evaluate(obs, env=self.env, tracker=self._tracker)
        self._fill_info(info, event)
        if terminated or truncated:
            info[INFO_KEY] = {**info[INFO_KEY], "episode": dict(self.episode_counts)}
        return obs, reward, terminated, truncated, info

    def _fill_info(self, info: dict[str, Any], event: TraceEvent | None) -> None:
        ev = self._ev
        assert ev is not None
        if event is None:  # the common case: one shared mask and never-mutated dict per BN state
            cached = self._info_cache.get(ev.key)
            if cached is None:
                cached = self._info_cache[ev.key] = (ev.action_mask, {
                    "active_subgoal": ev.active_subgoal_name, "event": None, "placement": self.placement
                })
            info[MASK_KEY], info[INFO_KEY] = cached
        else:
            info[MASK_KEY] = ev.action_mask
            info[INFO_KEY] = {"active_subgoal": ev.active_subgoal_name, "event": event, "placement": self.placement}

    def _record(self, proposed: int, d: Decision, ev: Evaluation) -> TraceEvent:
        counts = self.episode_counts
        counts[d.kind] += 1  # type: ignore[index]
        if d.blocked and d.kind != "blocked":
            counts["blocked"] += 1
        concerned = set(d.structural) | set(d.blocked)
        rules = {name: text for name, text in self._rule_text.items() if name in concerned}
        event = TraceEvent(
            step=self._step,
            episode=self._episode,
            placement=self.placement,
            kind=d.kind or "",
            policy_action=proposed,
            executed_action=d.executed,
            structural=d.structural,
            legal=d.legal,
            rules=rules,
            values=ev.values(),
            active_subgoal=ev.active_subgoal_name,
            blocked=d.blocked,
            reset_seed=self._reset_seed,
        )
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


# equal-hash keys of the navigation lookup that are not indices (a tuple: cheaper than a union per step)
_NOT_AN_INDEX = (bool, float, np.floating)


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
        self._nav_lut = dict(enumerate(self._nav))
        self.action_space = gym.spaces.Discrete(len(self._nav))

    def policy_to_env(self, action: Any) -> int:
        try:  # fast path: a valid int or numpy int (equal hashes); everything else is checked below
            hit = self._nav_lut.get(action)
        except TypeError:
            hit = None
        if hit is not None and not isinstance(action, _NOT_AN_INDEX):
            return hit
        hint = f" (SE's policy picks a navigation index for env actions {list(self._nav)}; the BN fires the rest)"
        return self._nav[check_discrete_action(action, len(self._nav), "SE navigation index", hint)]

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
