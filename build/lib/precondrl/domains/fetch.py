"""FetchPickAndPlace-v4: spec card, precondition BN (paper Figure 1, eq. 1) and env factory.

## Description
A 7-DoF Fetch arm on a table with a cube and a goal marker (on the table or above it). Move the
end-effector to the cube, close the gripper on it, and hold the cube at the goal. Env id
``FetchPickAndPlace-v4`` from gymnasium-robotics 1.4.2 (needs ``mujoco<3.12``: the ``fetch`` extra).

## Action space
``Box(-1, 1, (4,))``: ``dx, dy, dz`` end-effector motion (navigation, set by pi_theta) and the
gripper slot (index 3; -1 closes, +1 opens) - the structural action GRASP. Under SE the policy's
space is ``Box(-1, 1, (3,))`` and the BN sets the gripper.

## Observation (dict; ``observation`` is 25-dim)
| index | content |
|---|---|
| 0:3 | gripper position (m) |
| 3:6 | block position |
| 6:9 | block position relative to the gripper |
| 9:11 | finger joint widths (each 0 closed .. 0.05 open; about 0.024 each on the cube) |
| 11:14 | block rotation (Euler) |
| 14:17 | block linear velocity relative to the gripper |
| 17:20 | block angular velocity |
| 20:23 | gripper linear velocity |
| 23:25 | finger velocities |
``achieved_goal`` = block position, ``desired_goal`` = goal position. :func:`check_observation`
raises :class:`~precondrl.core.errors.ObservationLayoutError` for any other layout.

## BN (all thresholds in :class:`FetchThresholds`, metres)
States: ``gripper_pos``, ``block_pos``, ``finger_widths`` (sum of both), ``carried`` (distance block-gripper), ``goal_pos``.

Predicates:
* ``gripper_at_block`` = ||gripper_xy - block_xy|| < tau_reach and block_z - tau_below < gripper_z < block_z + tau_above
  (the paper writes gripper_z > block_z; at a grasp the gripper centre sits about 2 mm *below* the cube
  centre, so the comparison gets a small tolerance, and an upper bound so that "above the cube" means
  "between the fingers' reach");
  With ``lead`` = n > 0 it also holds where the gripper, moving on at its velocity (``gripper_vel``,
  a 6th state), enters that zone within n steps; with ``autofire_ahead=False`` the zone itself is a
  further predicate ``gripper_in_zone``, the grasp's ``fire_when`` (SV closes on its own only there);
  with ``autofire_at_goal=False`` the grasp's ``fire_when`` also asks ``~block_at_goal`` (SV does not close
  on its own on a cube that already lies in the goal);
* ``fingers_open`` = finger widths > tau_open;
* ``holding`` = finger widths < tau_closed and carried < tau_carry (eq. in section 3.1);
* ``block_at_goal`` = ||block - goal|| < tau_goal (0.05, the env's own success threshold).

Subgoals (ordered): ``reached`` = gripper_at_block | holding; ``grasped`` = reached & holding;
``transported`` = grasped & block_at_goal; ``held_at_goal`` = block_at_goal.

Rule (eq. 1): ``grasp`` = ``fingers_open & ~holding & reached``; declared effect ``holding``. The
fingers take a few steps to close (two on the cube from fully open), so ``precondrl check-bn`` treats
a run of consecutive closing steps as one firing (as the trace does), reads the rule where the
closing starts and looks for the effect within the slot's ``window`` steps of it (a closing
stopped earlier without the effect is inconclusive, not unsound). :class:`ScriptedPickPlace` is
the scripted controller those checks run.

Targets (``se_targets``, ``sl_targets``): the reach leg aims at the cube, or with ``hover > 0`` first
``hover`` above it until the gripper is within ``align`` of it in xy; then the goal.

Slot gate (see :mod:`precondrl.placements.compound`): close when GRASP is legal, keep closed while
``holding``, and for up to ``window`` steps after a firing while ``reached`` (the fingers need a
few steps to close); open otherwise.

## Rewards and termination
Sparse: 0 when the block is within 0.05 m of the goal, else -1; ``info["is_success"]``. Episodes
are truncated after 50 steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from precondrl.core.bn import PreconditionBN, Predicate, State, StructuralAction, Subgoal
from precondrl.core.errors import ObservationLayoutError
from precondrl.placements.compound import SlotSpec

__all__ = ["ENV_ID", "FetchThresholds", "ProportionalController", "ScriptedPickPlace", "SUCCESS_2CM",
           "make_bn", "make_slot", "make_env", "make_targets", "target_within", "check_observation", "cube_goal_distance",
           "GRIPPER"]

ENV_ID = "FetchPickAndPlace-v4"
GRIPPER = 3
OBS_DIM = 25
SUCCESS_2CM = 0.02  # the paper's success: the cube within 0.02 m of the goal at episode end (the env's is 0.05 m)


@dataclass(frozen=True)
class FetchThresholds:
    """Predicate thresholds (metres); defaults calibrated on the real env (see tests/domains/test_fetch.py)."""

    tau_reach: float = 0.02
    tau_below: float = 0.015
    tau_above: float = 0.01
    tau_open: float = 0.08
    tau_closed: float = 0.06
    tau_carry: float = 0.04
    tau_goal: float = 0.05
    window: int = 6
    still: bool = True  # SE: the arm stands still while the fingers close (SlotSpec.still)
    hover: float = 0.0  # targets: the reach leg aims this high above the cube until aligned over it (0: off)
    align: float = 0.02  # targets: xy distance to the cube under which the reach leg aims at the cube itself
    lead: int = 0  # gripper_at_block also where the gripper, moving on at its velocity, enters the zone within lead steps
    # with lead > 0 and autofire_ahead False, SV closes on its own only inside the zone itself (predicate
    # gripper_in_zone, grasp's fire_when); a request ahead of the zone still passes
    autofire_ahead: bool = True
    sv_release: bool = False  # SV: the policy may open the fingers on a held cube (SlotSpec.release)
    # False: SV does not close on its own on a cube already in the goal (grasp's fire_when adds ~block_at_goal);
    # a request there still passes
    autofire_at_goal: bool = True

    def __post_init__(self) -> None:
        flags = ("window", "still", "hover", "lead", "autofire_ahead", "sv_release", "autofire_at_goal")
        bad = {k: v for k, v in vars(self).items() if k not in flags and not v > 0}
        if bad or self.hover < 0 or self.window < 0 or self.lead < 0:
            raise ValueError(f"FetchThresholds: thresholds must be positive (hover, window, lead >= 0), got "
                             f"{bad or {'hover': self.hover, 'window': self.window, 'lead': self.lead}}")
        if self.hover > 0 and self.align < self.tau_reach:
            # else the hover point's own zone (tau_reach wide) would pay the leg reward without a switch
            raise ValueError(f"FetchThresholds: align ({self.align}) must be >= tau_reach ({self.tau_reach}) "
                             "when hover > 0, so that reaching the hover point always hands over to the cube")


def _o(obs: Any) -> np.ndarray:
    return obs["observation"]


def _in_zone(d: np.ndarray, th: FetchThresholds) -> Any:
    """Offset ``d`` (gripper minus block) inside the grasp zone (``gripper_at_block``)."""
    return (np.linalg.norm(d[..., :2], axis=-1) < th.tau_reach) & (d[..., 2] > -th.tau_below) & (d[..., 2] < th.tau_above)


def check_observation(obs: Any) -> None:
    """Raise :class:`ObservationLayoutError` unless ``obs`` is a Fetch goal dict with a 25-dim observation."""
    if not isinstance(obs, dict) or not {"observation", "desired_goal", "achieved_goal"} <= set(obs):
        keys = sorted(obs) if isinstance(obs, dict) else type(obs).__name__
        raise ObservationLayoutError(
            f"Fetch BN expects a dict with observation/achieved_goal/desired_goal, got {keys}; "
            "wrap the raw FetchPickAndPlace-v4 env, not a flattened one")
    shape = np.shape(obs["observation"])
    if shape[-1:] != (OBS_DIM,) or np.shape(obs["desired_goal"])[-1:] != (3,):
        raise ObservationLayoutError(
            f"Fetch BN expects observation[..., 25] and desired_goal[..., 3], got {shape} and "
            f"{np.shape(obs['desired_goal'])}; see the index layout in precondrl.domains.fetch")


def make_bn(th: FetchThresholds | None = None) -> PreconditionBN:
    """The Fetch precondition BN of Figure 1 (4 predicates, 4 subgoals, GRASP)."""
    th = th or FetchThresholds()
    states = [
        State("gripper_pos", lambda o: _o(o)[..., 0:3], doc="end-effector position"),
        State("block_pos", lambda o: _o(o)[..., 3:6], doc="cube position"),
        State("finger_widths", lambda o: _o(o)[..., 9] + _o(o)[..., 10], doc="sum of both finger joints"),
        State("carried", lambda o: np.linalg.norm(_o(o)[..., 6:9], axis=-1), doc="cube-gripper distance"),
        State("goal_pos", lambda o: o["desired_goal"], doc="goal position"),
    ]

    def at_block(g: np.ndarray, b: np.ndarray) -> Any:
        return _in_zone(g - b, th)

    def at_block_ahead(g: np.ndarray, b: np.ndarray, v: np.ndarray) -> Any:
        return np.logical_or.reduce([_in_zone(g + k * v - b, th) for k in range(th.lead + 1)])

    at_block_pred = Predicate("gripper_at_block", ("gripper_pos", "block_pos"), at_block)
    if th.lead > 0:
        states.append(State("gripper_vel", lambda o: _o(o)[..., 20:23], doc="end-effector displacement per env step"))
        at_block_pred = Predicate("gripper_at_block", ("gripper_pos", "block_pos", "gripper_vel"), at_block_ahead)
    in_zone = th.lead > 0 and not th.autofire_ahead
    predicates = [
        at_block_pred,
        *([Predicate("gripper_in_zone", ("gripper_pos", "block_pos"), at_block)] if in_zone else []),
        Predicate("fingers_open", ("finger_widths",), lambda w: w > th.tau_open),
        Predicate("holding", ("finger_widths", "carried"), lambda w, c: (w < th.tau_closed) & (c < th.tau_carry)),
        Predicate("block_at_goal", ("block_pos", "goal_pos"),
                  lambda b, g: np.linalg.norm(b - g, axis=-1) < th.tau_goal),
    ]
    subgoals = [
        Subgoal("reached", "gripper_at_block | holding"),
        Subgoal("grasped", "reached & holding"),
        Subgoal("transported", "grasped & block_at_goal"),
        Subgoal("held_at_goal", "block_at_goal"),
    ]
    return PreconditionBN(
        name="fetch-pick-place",
        n_actions=2,
        states=states,
        predicates=predicates,
        subgoals=subgoals,
        structural=[StructuralAction("grasp", 1, "fingers_open & ~holding & reached", serves="grasped", effect="holding",
                                     fire_when=_grasp_fire_when(in_zone, th.autofire_at_goal))],
        navigation=(0,),
        action_names=("move", "grasp"),
    )


def _grasp_fire_when(in_zone: bool, at_goal: bool) -> str | None:
    """The grasp's ``fire_when``: where SV may close on its own (None: wherever the rule holds)."""
    parts = (["gripper_in_zone"] if in_zone else []) + ([] if at_goal else ["~block_at_goal"])
    return " & ".join(parts) or None


def make_slot(th: FetchThresholds | None = None) -> SlotSpec:
    """The gripper slot: -1 closes, +1 opens; kept closed while holding and inside the grasp window."""
    th = th or FetchThresholds()
    return SlotSpec("grasp", GRIPPER, fire_value=-1.0, idle_value=1.0, hold="holding", keep="reached",
                    window=th.window, still=th.still, release=th.sv_release)


class _CheckedLayout(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Validate the observation layout at every reset (a wrong env fails before the BN reads it)."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        check_observation(obs)
        return obs, info


def make_targets(th: FetchThresholds | None = None) -> dict[str | None, Any]:
    """g*'s target for the gripper: the block until it is held, then the goal (see :func:`target_within`).

    With ``th.hover > 0`` the reach leg is a pre-grasp approach: while the gripper is more than
    ``th.align`` from the cube in xy it aims ``th.hover`` above the cube, then at the cube, so the
    fingers come down around it instead of pushing it from the side. The leg's reward is still
    earned only at the cube: ``align >= tau_reach`` hands the target over before the hover zone pays.
    """
    th = th or FetchThresholds()

    def block(o: Any) -> np.ndarray:
        return _o(o)[..., 3:6]

    def hover(o: Any) -> np.ndarray:
        b = block(o)
        far = np.linalg.norm(_o(o)[..., 0:2] - b[..., :2], axis=-1) > th.align
        return b + np.where(far, th.hover, 0.0)[..., None] * np.array([0.0, 0.0, 1.0])

    def goal(o: Any) -> np.ndarray:
        return o["desired_goal"]

    return {"reached": hover if th.hover > 0 else block, "grasped": block, "transported": goal, "held_at_goal": goal, None: goal}


def target_within(th: FetchThresholds | None = None) -> Any:
    """The leg test of :func:`make_targets`: the gripper inside the grasp zone around the target.

    Around the block it is exactly ``gripper_at_block`` (a reached target is a legal grasp); around
    the goal, with the block held between the fingers, it puts the block within the env's 0.05 m.
    """
    th = th or FetchThresholds()

    def within(achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        return _in_zone(achieved - desired, th)

    return within


def make_env(placement: Literal["raw", "baseline", "sv", "se", "se_targets", "sl", "sl_targets"] = "baseline", *,
             tracer: Any = None,
             thresholds: FetchThresholds | None = None, max_episode_steps: int | None = None,
             sl_head: Any = None, sl_training: bool = True, seed: int = 0, bn: PreconditionBN | None = None,
             **_: Any) -> gym.Env[Any, Any]:
    """FetchPickAndPlace-v4 wrapped for a placement.

    ``sl``: a :class:`~precondrl.placements.compound_learner.CompoundLearner`; pass ``sl_head`` (the
    training env's ``head``) and ``sl_training=False`` for an evaluation env.
    ``se_targets``: SE plus :class:`~precondrl.placements.targets.SubgoalTargets`: the policy's goal is
    g*'s target (the block, then the goal) and its achieved goal the gripper, as in the taxi's legs.
    ``sl_targets``: the same targets over SL (P_psi still decides the gripper, with no mask), with the
    learner's two-class head and uniform label memory (``phases=False, balanced=False``).
    ``bn``: the precondition BN the wrappers read instead of ``make_bn(thresholds)`` (e.g. one whose
    rules were altered, to test what a placement reads); the slot still comes from ``thresholds``.
    """
    import gymnasium_robotics

    from precondrl.placements.compound import CompoundEnforcer, CompoundObserver, CompoundVerifier
    from precondrl.placements.compound_learner import CompoundLearner
    from precondrl.placements.targets import SubgoalTargets

    def with_targets(placed: gym.Env[Any, Any]) -> gym.Env[Any, Any]:
        return SubgoalTargets(placed, make_targets(thresholds), achieved=lambda o: _o(o)[..., 0:3], within=target_within(thresholds))

    gym.register_envs(gymnasium_robotics)
    kw: dict[str, Any] = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
    env: gym.Env[Any, Any] = gym.make(ENV_ID, **kw)
    if placement == "raw":
        return env
    env = _CheckedLayout(env)
    bn, slot = (make_bn(thresholds) if bn is None else bn), make_slot(thresholds)
    if placement == "se":
        return CompoundEnforcer(env, bn, slot, tracer=tracer)
    if placement == "se_targets":
        return with_targets(CompoundEnforcer(env, bn, slot, tracer=tracer))
    if placement == "sv":
        return CompoundVerifier(env, bn, slot, tracer=tracer)
    if placement in ("sl", "sl_targets"):
        # sl_targets keeps the learner it was measured with: fire / no fire, one uniformly sampled label ring
        legacy = {} if placement == "sl" else {"phases": False, "balanced": False}
        learner = CompoundLearner(env, bn, slot, tracer=tracer, seed=seed, head=sl_head, training=sl_training, **legacy)
        return learner if placement == "sl" else with_targets(learner)
    if placement == "baseline":
        return CompoundObserver(env, bn, slot, tracer=tracer)
    raise ValueError(f"unknown placement {placement!r}; use raw, baseline, sv, se, se_targets, sl or sl_targets")


class ScriptedPickPlace:
    """A scripted pick-and-place controller (a test oracle, not a learner), ``policy(obs, env)``.

    Moves the gripper above the cube, down onto it, stands still while the gripper closes, then
    carries the cube to the goal. It reads ``gripper_at_block``, ``holding`` and ``reached`` from
    the wrapper's BN evaluation (``env.get_wrapper_attr("evaluation")``).

    Args:
        navigation_only: return the 3-D motion only (under
            :class:`~precondrl.placements.compound.CompoundEnforcer`, which sets the gripper);
            otherwise a 4-D action that also closes the gripper at the cube and keeps it closed.
        gain: proportional gain of the motion towards the target (clipped to [-1, 1]).

    Example:
        >>> env = CompoundObserver(make_env("raw"), make_bn(), make_slot())  # doctest: +SKIP
        >>> ctl = ScriptedPickPlace(); ctl.reset(0); obs, _ = env.reset(seed=0)  # doctest: +SKIP
        >>> env.step(ctl(obs, env))  # doctest: +SKIP
    """

    def __init__(self, navigation_only: bool = False, gain: float = 10.0) -> None:
        self.navigation_only, self.gain = navigation_only, gain
        self._closing = False

    def reset(self, seed: int) -> None:
        """Start an episode (the controller is deterministic; ``seed`` is accepted for the policy protocol)."""
        self._closing = False

    def __call__(self, obs: Any, env: gym.Env[Any, Any]) -> np.ndarray:
        """The action for ``obs``: move the gripper to the cube, close it, carry the cube to the goal."""
        v = env.get_wrapper_attr("evaluation").values()
        x = _o(obs)
        grip, blk = x[0:3], x[3:6]
        if v["holding"]:
            tgt = obs["desired_goal"]
        elif v["gripper_at_block"] or self._closing:
            tgt = grip  # stand still while the fingers close
        else:
            tgt = blk + np.array([0.0, 0.0, 0.04]) if np.linalg.norm(grip[:2] - blk[:2]) > 0.01 else blk
        motion = np.clip((tgt - grip) * self.gain, -1.0, 1.0).astype(np.float32)
        if self.navigation_only:
            return motion
        self._closing = bool(v["holding"] or v["gripper_at_block"] or (self._closing and v["reached"]))
        return np.append(motion, np.float32(-1.0 if self._closing else 1.0)).astype(np.float32)


def cube_goal_distance(env: gym.Env[Any, Any]) -> float:
    """The cube's distance to the env's own goal now (metres), read from the unwrapped env.

    Whatever the wrappers hand the policy as its goals (``se_targets`` rewrites them), this is the
    task's distance: the raw env's ``achieved_goal`` (the cube) against its ``goal``. At an episode's
    end, ``< SUCCESS_2CM`` is the paper's success and ``< 0.05`` the env's ``is_success``.
    """
    raw: Any = env.unwrapped
    return float(np.linalg.norm(raw._get_obs()["achieved_goal"] - raw.goal))


class ProportionalController:
    """The reference policy ``a = clip(gain * (desired_goal - achieved_goal), -1, 1)``: no learning.

    It moves the policy's achieved point straight at its desired goal. On ``make_env("se_targets")``
    those are the gripper and g*'s target (the cube, then the goal) while SE closes the gripper, so
    this controller solves the task with no learning at all: what that variant's design gives for
    free (the table's ``p_controller_targets`` row). On ``make_env("se")`` they are the cube and the
    env's goal, and a 3-D motion that pushes at nothing rarely moves the cube there.

    Args:
        gain: proportional gain (metres to action units); the issue's controller uses 10.

    Raises:
        ValueError: ``gain`` is not a positive finite number.

    Example:
        >>> env = make_env("se_targets")  # doctest: +SKIP
        >>> ctl = ProportionalController(); obs, _ = env.reset(seed=0)  # doctest: +SKIP
        >>> obs, *_ = env.step(ctl(obs))  # doctest: +SKIP
    """

    def __init__(self, gain: float = 10.0) -> None:
        if not (isinstance(gain, int | float) and np.isfinite(gain) and gain > 0):
            raise ValueError(f"ProportionalController: gain must be a positive finite number, got {gain!r}")
        self.gain = float(gain)

    def __call__(self, obs: Any) -> np.ndarray:
        """The motion for one goal-dict observation (``desired_goal``/``achieved_goal``, 3-D each).

        Raises:
            ObservationLayoutError: ``obs`` is not a dict with 3-D ``desired_goal`` and ``achieved_goal``.
        """
        if not isinstance(obs, dict) or not {"desired_goal", "achieved_goal"} <= set(obs):
            keys = sorted(obs) if isinstance(obs, dict) else type(obs).__name__
            raise ObservationLayoutError(f"ProportionalController expects a goal dict with desired_goal and "
                                         f"achieved_goal, got {keys}")
        desired, achieved = np.asarray(obs["desired_goal"]), np.asarray(obs["achieved_goal"])
        if desired.shape != (3,) or achieved.shape != (3,):
            raise ObservationLayoutError(f"ProportionalController expects 3-D goals, got desired_goal {desired.shape} "
                                         f"and achieved_goal {achieved.shape}")
        return np.clip(self.gain * (desired - achieved), -1.0, 1.0).astype(np.float32)
