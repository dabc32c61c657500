"""Success of a goal-conditioned SB3-API policy on seeded episodes: the env's ``is_success`` and the final goal distance."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import nullcontext
from typing import Any

import gymnasium as gym
import numpy as np

from precondrl.core.trace import add_counts, episode_counts

__all__ = ["SUCCESS_RADIUS", "actor_in_use", "evaluate_success"]

SUCCESS_RADIUS = 0.02
"""Final goal distance (the goal's units; Fetch: metres) under which an episode counts in ``success_2cm``,
the paper's Fetch success (the env's own ``is_success`` uses 0.05 m)."""


def evaluate_success(model: Any, make_env: Callable[[], gym.Env[Any, Any]], episodes: int, seed: int,
                     deterministic: bool = True, obs_norm: Any = None, averaged: bool = True) -> dict[str, Any]:
    """``is_success`` at each episode's final step, over ``episodes`` seeded episodes, plus trace counts.

    ``success`` lists the episodes' outcomes in seed order (episode k ran on ``seed + k``).

    ``obs_norm``: the training ``VecNormalize`` (if any); its frozen statistics normalise what the model sees.
    ``averaged``: act with the model's averaged actor (:class:`~precondrl.agents.sac_hooks.PolicyAverageMixin`) when it keeps one.
    """
    with actor_in_use(model, averaged):
        res = _success(model, make_env, episodes, seed, deterministic, obs_norm)
    return {**res, "deterministic": deterministic, "averaged": averaged and _averages(model)}


def _averages(model: Any) -> bool:
    return getattr(model, "ema_params", None) is not None


def actor_in_use(model: Any, averaged: bool) -> Any:
    """The averaged actor's context (:meth:`~precondrl.agents.sac_hooks.PolicyAverageMixin.averaged_actor`) or a no-op."""
    return model.averaged_actor() if averaged and _averages(model) else nullcontext()


def _success(model: Any, make_env: Callable[[], gym.Env[Any, Any]], episodes: int, seed: int,
             deterministic: bool, obs_norm: Any) -> dict[str, Any]:
    env = make_env()
    successes: list[float] = []
    distances: list[float | None] = []
    counts: dict[str, int] = {}
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done = False
        while not done:
            seen = obs if obs_norm is None else obs_norm.normalize_obs(obs)
            action, _ = model.predict(seen, deterministic=deterministic)
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        successes.append(float(info.get("is_success", 0.0)))
        distances.append(_final_distance(env))
        add_counts(counts, episode_counts(info))
    env.close()
    out: dict[str, Any] = {"success_rate": float(np.mean(successes)), "episodes": episodes, "trace_counts": counts,
                           "success": [int(x) for x in successes]}
    final = [d for d in distances if d is not None]
    if len(final) == len(distances):  # the paper's success: within 0.02 m of the goal at the episode's end
        out["final_distance"] = [round(d, 6) for d in final]
        out["success_2cm"] = float(np.mean(np.array(final) < SUCCESS_RADIUS))
    return out


def _final_distance(env: gym.Env[Any, Any]) -> float | None:
    """The raw goal env's achieved goal to its goal (Fetch: cube to goal, metres); None for another env."""
    raw: Any = env.unwrapped
    goal, get_obs = getattr(raw, "goal", None), getattr(raw, "_get_obs", None)
    if goal is None or get_obs is None:
        return None
    return float(np.linalg.norm(get_obs()["achieved_goal"] - goal))
