"""Hand pi_theta the navigation target of the active subgoal g* (goal-conditioned envs, HER).

The paper's taxi gives the policy the current leg's target (passenger, then destination); this
wrapper does the same for any goal-conditioned env: the BN's g* picks which target the policy
must bring its *achieved* point to, and the reward is the leg's sparse reward. On Fetch with SE the
gripper is the BN's business, so the policy only moves the gripper: to the block while g* is
``reached`` or ``grasped``, then to the goal. The env's own ``info["is_success"]`` (the task) is
left untouched, so evaluation still measures the task.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from precondrl.core.errors import BNValidationError

__all__ = ["SubgoalTargets"]

Target = Callable[[Any], np.ndarray]


class SubgoalTargets(gym.Wrapper[Any, Any, Any, Any], gym.utils.RecordConstructorArgs):
    """Rewrite ``desired_goal`` / ``achieved_goal`` and the reward by the active subgoal.

    Args:
        env: a goal-dict env wrapped (somewhere inside) by a placement wrapper that exposes
            ``evaluation`` (Observer, Enforcer, CompoundEnforcer, ...).
        targets: subgoal name -> function of the observation giving that leg's target;
            ``None`` is the key used once every subgoal holds. Every subgoal of the BN needs one.
        achieved: function of the observation giving the point the policy moves.
        distance_threshold: a leg is achieved when ``||achieved - target|| < distance_threshold``.
        within: instead of a distance, ``within(achieved, desired) -> bool array`` (batched over
            leading axes), e.g. a box around the target; give exactly one of the two.

    ``compute_reward(achieved, desired, info)`` is the leg reward (0 reached, -1 otherwise), a pure
    function of the two goals, so HER relabelling stays consistent.

    Raises:
        BNValidationError: no placement wrapper inside, or a subgoal without a target.
        ValueError: neither or both of ``distance_threshold`` and ``within``, or a threshold <= 0.
    """

    def __init__(self, env: gym.Env[Any, Any], targets: Mapping[str | None, Target], achieved: Target,
                 distance_threshold: float | None = None,
                 within: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, targets=targets, achieved=achieved,
                                                 distance_threshold=distance_threshold, within=within)
        gym.Wrapper.__init__(self, env)
        try:
            bn = env.get_wrapper_attr("bn")
        except AttributeError:
            raise BNValidationError("SubgoalTargets needs a placement wrapper (e.g. CompoundEnforcer) inside it") from None
        missing = [n for n in (*bn.subgoal_names, None) if n not in targets]
        if missing:
            raise BNValidationError(f"SubgoalTargets: no target for subgoal(s) {missing}; give one per subgoal "
                                    "and one for None (every subgoal met)")
        if (distance_threshold is None) == (within is None):
            raise ValueError("give SubgoalTargets exactly one of distance_threshold and within")
        if distance_threshold is not None and not distance_threshold > 0:
            raise ValueError(f"distance_threshold must be positive, got {distance_threshold!r}")
        self.targets = dict(targets)
        self.achieved = achieved
        self.distance_threshold = distance_threshold
        self.within = within if within is not None else self._closer_than(float(distance_threshold))  # type: ignore[arg-type]

    def _rewrite(self, obs: Any) -> Any:
        g = self.env.get_wrapper_attr("evaluation").active_subgoal_name
        return {**obs, "achieved_goal": np.asarray(self.achieved(obs), dtype=obs["achieved_goal"].dtype),
                "desired_goal": np.asarray(self.targets[g](obs), dtype=obs["desired_goal"].dtype)}

    @staticmethod
    def _closer_than(threshold: float) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        return lambda a, d: np.linalg.norm(a - d, axis=-1) < threshold

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any) -> np.ndarray:
        """0 where the achieved goal is ``within`` the desired one, else -1 (HER relabels through this)."""
        hit = self.within(np.asarray(achieved_goal), np.asarray(desired_goal))
        return np.asarray(hit).astype(np.float32) - 1.0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env; the first observation's desired goal is the active subgoal's target."""
        obs, info = self.env.reset(**kwargs)
        return self._rewrite(obs), info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env; the goal is rewritten to the active subgoal's target and the reward recomputed for it."""
        obs, _, terminated, truncated, info = self.env.step(action)
        obs = self._rewrite(obs)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info
