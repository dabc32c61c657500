"""Placements on compound actions: a continuous motion plus one structural slot (e.g. a gripper).

On Fetch a step is one compound action ``(dx, dy, dz, gripper)``: pi_theta sets the motion
(navigation), the BN decides the structural slot. The BN declares the structural action with a
conceptual id (``GRASP`` = 1, navigation ``MOVE`` = 0); :class:`SlotSpec` says which action
entry it drives and with which values.

The slot gate (shared by SV, SE and the labels of SL), evaluated every step:

1. the structural rule holds (GRASP legal)        -> fire (close), open a window of ``window`` steps
   (SV with a ``fire_when``: only on the policy's request, during a firing, or where ``fire_when`` holds);
2. ``hold`` holds (e.g. ``holding``)              -> keep firing (keep the gripper closed)
   (SV with ``release``: unless the policy asks for the idle value; that ends the firing and its window);
3. the window is open and ``keep`` holds          -> keep firing (fingers still closing on the block);
4. otherwise                                      -> idle value (open).

So the slot fires only in states where the BN's rule, hold or keep condition is grounded: the
gripper never closes on nothing. SE replaces the slot outright (the policy's action space loses
that dimension); SV overrides a full-width policy's slot at inference (``fired`` if the policy
asked for it, ``autofired`` if not, ``blocked`` if it asked while nothing allows it);
:class:`CompoundObserver` leaves the action alone and traces ``illegal`` firings (baseline, SL).
The executed full action is in ``info["precond"]["executed_action"]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from precondrl.core.bn import Evaluation, PreconditionBN
from precondrl.core.errors import ActionSpaceMismatchError, BNValidationError, InvalidActionError
from precondrl.core.rules import parse_rule
from precondrl.core.trace import EpisodeCounts, TraceEvent, Tracer
from precondrl.placements.wrappers import INFO_KEY

__all__ = ["SlotSpec", "SlotGate", "CompoundObserver", "CompoundVerifier", "CompoundEnforcer"]


@dataclass(frozen=True)
class SlotSpec:
    """Which entry of a Box action the structural action drives, and how.

    Attributes:
        structural: name of the BN's structural action that fires the slot (e.g. ``"grasp"``).
        index: position of the slot in the env's action vector.
        fire_value / idle_value: slot value when firing / idle (Fetch: -1 closes, +1 opens).
        hold: rule over BN names under which a firing is kept up (``"holding"``).
        keep: rule that must hold to keep firing inside the window after a firing (``"reached"``).
        window: steps a firing is kept up while ``keep`` holds (fingers take steps to close).
        still: under SE, the motion entries are zeroed while a firing is under way (rule or window,
            not hold): the end-effector stands still while the fingers close, as a grasp primitive
            does; the policy's motion resumes once ``hold`` holds.
        release: under SV, a policy that asks for the idle value while only ``hold`` keeps the slot
            firing gets it (letting go is no structural action), and the firing's window closes, so
            the gate does not close again on its own until the rule holds anew; False: the gate holds on.
    """

    structural: str
    index: int
    fire_value: float = -1.0
    idle_value: float = 1.0
    hold: str = "false"
    keep: str = "false"
    window: int = 0
    still: bool = False
    release: bool = False

    def fires(self, value: float) -> bool:
        """Whether a policy's slot value asks for the structural action (closer to fire than idle)."""
        return abs(value - self.fire_value) < abs(value - self.idle_value)


class SlotGate:
    """The per-step slot decision; holds the window counter (reset it on env reset).

    Args:
        bn: the BN whose structural action ``slot.structural`` drives the slot.
        slot: which action entry, with which values, hold and keep conditions.
        verifier: the gate serves SV, whose policy sets the slot too (``decide(ev, asked)``). It reads
            the action's ``fire_when``: where the rule holds but ``fire_when`` does not, the gate fires
            only on the policy's request or to continue a firing under way, never on its own initiative;
            and the slot's ``release``. SE and SL's labels read neither.
    """

    def __init__(self, bn: PreconditionBN, slot: SlotSpec, *, verifier: bool = False) -> None:
        names = [sa.name for sa in bn.structural]
        if slot.structural not in names:
            raise BNValidationError(f"SlotSpec names structural action {slot.structural!r}; the BN has {names}")
        if slot.window < 0:
            raise BNValidationError(f"SlotSpec.window must be >= 0, got {slot.window}")
        self.bn, self.slot = bn, slot
        self.i = names.index(slot.structural)
        self.fire_when = verifier and bn.fire_rules[self.i] is not None
        self.release = verifier and slot.release
        self.reads_request = self.fire_when or self.release  # whether decide reads ``asked``
        self.hold = parse_rule(slot.hold)
        self.keep = parse_rule(slot.keep)
        known = set(bn.predicate_names) | set(bn.subgoal_names)
        for r in (self.hold, self.keep):
            unknown = r.names() - known
            if unknown:
                raise BNValidationError(f"SlotSpec rule {str(r)!r} names {sorted(unknown)}, unknown to the BN")
        self.rule_text = bn.rule_text(self.i)
        self.timer = 0

    def reset(self) -> None:
        """Close the window (a new episode starts with no firing to extend)."""
        self.timer = 0

    def decide(self, ev: Evaluation, asked: bool = False) -> tuple[bool, str]:
        """(fire?, reason) with reason in ``rule``, ``hold``, ``release``, ``window``, ``idle``; advances the window.

        ``asked``: the policy requests the firing (read only by a verifier's gate, see ``reads_request``).
        """
        if ev.legal[self.i] and (not self.fire_when or asked or self.timer > 0 or ev.fireable[self.i]):
            self.timer = self.slot.window
            return True, "rule"
        values = ev.values()
        if self.hold.evaluate(values):
            if self.release and not asked:  # the policy lets go of what it holds
                self.timer = 0
                return False, "release"
            return True, "hold"
        if self.timer > 0 and self.keep.evaluate(values):
            self.timer -= 1
            return True, "window"
        self.timer = 0
        return False, "idle"

    def grounded(self, ev: Evaluation) -> bool:
        """Whether firing now is allowed by the rule or the hold condition (the legality the trace checks)."""
        return bool(ev.legal[self.i]) or self.hold.evaluate(ev.values())


class CompoundObserver(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Evaluate the BN every step on a compound-action env; trace slot firings, change nothing.

    A firing is traced when it starts (the slot switches to the fire value): ``fired`` if the slot
    gate allows firing in that state, ``illegal`` if not. ``info["precond"]["episode"]`` also
    counts every step the slot fired (``slot_fire_steps``) and those the gate did not allow
    (``slot_fire_ungrounded``: 0 under SV and SE by construction).
    """

    placement = "observe"
    verifier = False  # whether the policy sets the slot too (SV): the gate reads fire_when and release

    def __init__(self, env: gym.Env[Any, Any], bn: PreconditionBN, slot: SlotSpec, *,
                 tracer: Tracer | None = None) -> None:
        # references, not copies; subclasses record their own arguments first (the first record wins)
        gym.utils.RecordConstructorArgs.__init__(self, bn=bn, slot=slot, tracer=tracer, _disable_deepcopy=True)
        gym.Wrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ActionSpaceMismatchError(
                f"{type(self).__name__} needs a 1-D Box action space (motion + slot), got {space}; "
                "use Observer/Verifier/Enforcer for Discrete actions")
        if not 0 <= slot.index < space.shape[0]:
            raise ActionSpaceMismatchError(f"slot index {slot.index} is out of range for action space {space}")
        self.bn, self.slot, self.tracer = bn, slot, tracer
        self.gate = SlotGate(bn, slot, verifier=self.verifier)
        self._tracker = bn.new_tracker()
        self._ev: Evaluation | None = None
        self._step, self._episode = 0, -1
        self._firing = False
        self._reset_seed: int | None = None
        self.env_index: int | None = None  # this env's index in a vector env (MaskedVectorEnv sets it), for traces
        self._full_dim = int(space.shape[0])
        self.episode_counts = EpisodeCounts()

    @property
    def evaluation(self) -> Evaluation:
        """The BN's evaluation of the current observation.

        Raises:
            gym.error.ResetNeeded: before the first ``reset()``.
        """
        if self._ev is None:
            raise gym.error.ResetNeeded("call reset() before reading the BN evaluation")
        return self._ev

    def _check(self, action: Any, dim: int) -> np.ndarray:
        """``action`` as a float32 array of shape ``(dim,)``; raise InvalidActionError naming a bad one."""
        hint = " (the motion only: the BN sets the structural slot)" if dim < self._full_dim else ""
        try:  # anything numpy reads as real numbers (lists, float and int arrays, tensors); not bools or strings
            raw = np.asarray(action)
            a = np.asarray(raw, dtype=np.float32) if raw.dtype.kind in "fiu" else None
        except Exception:  # ragged lists, objects numpy cannot read
            a = None
        if a is None:
            raise InvalidActionError(f"{type(self).__name__}: action {action!r:.100} is not an array of real numbers; "
                                     f"pass floats of shape ({dim},){hint}")
        if a.shape != (dim,):
            raise InvalidActionError(f"{type(self).__name__}: action {action!r:.100} has shape {a.shape}, "
                                     f"expected ({dim},){hint}")
        if not np.isfinite(a).all():
            raise InvalidActionError(f"{type(self).__name__}: action {a.tolist()} is not finite (NaN or infinity, "
                                     f"in float32); pass finite floats of shape ({dim},){hint}")
        return a

    def to_env_action(self, action: Any, allowed: bool, reason: str) -> tuple[np.ndarray, str | None]:
        """The executed full action and the event kind at a firing's start. Observer: action unchanged."""
        a = self._check(action, self._full_dim).copy()  # info["precond"]["executed_action"] never aliases the caller's array
        starts = self.slot.fires(float(a[self.slot.index])) and not self._firing
        return a, ("fired" if allowed else "illegal") if starts else None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the env, the BN's latches and the slot window, and evaluate the first observation."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._reset_seed = seed
        self.bn.reseed(seed)
        self._tracker.reset()
        self.gate.reset()
        self._firing = False
        self._step, self._episode = 0, self._episode + 1
        self.episode_counts = {**EpisodeCounts(), "slot_fire_steps": 0, "slot_fire_ungrounded": 0}
        self._ev = self.bn.evaluate(obs, env=self.env, tracker=self._tracker)
        info[INFO_KEY] = {"active_subgoal": self._ev.active_subgoal_name, "event": None, "placement": self.placement}
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step with the slot set by the placement (:meth:`to_env_action`), trace the firing, evaluate the next observation."""
        ev = self._ev
        if ev is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        asked = self.gate.reads_request and self.slot.fires(float(self._check(action, self._full_dim)[self.slot.index]))
        allowed, reason = self.gate.decide(ev, asked)
        executed, kind = self.to_env_action(action, allowed, reason)
        fires = self.slot.fires(float(executed[self.slot.index]))
        self.episode_counts["slot_fire_steps"] += int(fires)
        self.episode_counts["slot_fire_ungrounded"] += int(fires and not allowed)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        event = self._record(action, executed, kind, allowed, ev) if kind is not None else None
        self._firing = fires
        self._step += 1
        self._ev = self.bn.evaluate(obs, env=self.env, tracker=self._tracker)
        info[INFO_KEY] = {"active_subgoal": self._ev.active_subgoal_name, "event": event, "placement": self.placement,
                          "executed_action": executed}
        if terminated or truncated:
            info[INFO_KEY]["episode"] = dict(self.episode_counts)
        return obs, reward, terminated, truncated, info

    def _record(self, policy_action: Any, executed: np.ndarray, kind: str, allowed: bool, ev: Evaluation) -> TraceEvent:
        self.episode_counts[kind] += 1
        event = TraceEvent(
            step=self._step, episode=self._episode, placement=self.placement, kind=kind,
            policy_action=np.asarray(policy_action, dtype=float).round(4).tolist(),
            executed_action=executed.astype(float).round(4).tolist(), structural=(self.slot.structural,),
            legal=None if kind == "blocked" else allowed, rules={self.slot.structural: self.gate.rule_text},
            values=ev.values(), active_subgoal=ev.active_subgoal_name,
            blocked=(self.slot.structural,) if kind == "blocked" else (), reset_seed=self._reset_seed,
            env_index=self.env_index,
        )
        if self.tracer is not None:
            self.tracer.record(event)
        return event


class CompoundVerifier(CompoundObserver):
    """SV on a compound action: the trained policy's slot value is overridden by the slot gate.

    Where the BN gives the slot's action a ``fire_when`` condition, the gate fires on its own
    initiative only where that holds too; a request passes wherever the rule holds.
    """

    placement = "sv"
    verifier = True

    def to_env_action(self, action: Any, allowed: bool, reason: str) -> tuple[np.ndarray, str | None]:
        """The policy's action with the slot set by the gate, and the event kind (a block, or a firing's start)."""
        a = self._check(action, self._full_dim).copy()
        asked = self.slot.fires(float(a[self.slot.index]))
        a[self.slot.index] = self.slot.fire_value if allowed else self.slot.idle_value
        if allowed and not self._firing:
            return a, "fired" if asked else "autofired"
        if asked and not allowed:
            return a, "blocked"
        return a, None


class CompoundEnforcer(CompoundObserver):
    """SE on a compound action: the policy's action space loses the slot; the BN sets it every step."""

    placement = "se"

    def __init__(self, env: gym.Env[Any, Any], bn: PreconditionBN, slot: SlotSpec, *,
                 tracer: Tracer | None = None) -> None:
        super().__init__(env, bn, slot, tracer=tracer)
        space = env.action_space
        keep = [i for i in range(self._full_dim) if i != slot.index]
        self._keep = np.array(keep)
        self.action_space = gym.spaces.Box(space.low[keep], space.high[keep], dtype=np.float32)  # type: ignore[attr-defined]

    def to_env_action(self, action: Any, allowed: bool, reason: str) -> tuple[np.ndarray, str | None]:
        """The policy's motion with the slot the gate sets inserted (motion zeroed while ``still`` fires), and the event kind."""
        motion = self._check(action, self._full_dim - 1)
        a = np.empty(self._full_dim, dtype=np.float32)
        a[self._keep] = 0.0 if self.slot.still and reason in ("rule", "window") else motion
        a[self.slot.index] = self.slot.fire_value if allowed else self.slot.idle_value
        return a, "autofired" if allowed and not self._firing else None
