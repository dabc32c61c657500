"""Placements inside Gymnasium vector envs (``SyncVectorEnv``, ``AsyncVectorEnv``).

Every placement wrapper works unchanged as a sub-env; the vector env stacks its ``info``:
``info["action_mask"]`` is ``(num_envs, n_actions)`` and ``info["precond"]`` a dict of per-env
arrays (``info["precond"]["event"][i]`` is sub-env ``i``'s :class:`~precondrl.core.trace.TraceEvent`
or None). :class:`MaskedVectorEnv` adds what a single env has and a vector env lacks:
``action_masks()`` stacked per sub-env (the sb3-contrib protocol) and the sub-env's index on
every trace event.

Example:
    >>> import gymnasium as gym
    >>> from precondrl.domains.obstructed_maze import make_env  # doctest: +SKIP
    >>> vec = MaskedVectorEnv(gym.vector.SyncVectorEnv([lambda: make_env("sv")] * 4))  # doctest: +SKIP
    >>> obs, info = vec.reset(seed=0)  # doctest: +SKIP
    >>> vec.action_masks().shape  # doctest: +SKIP
    (4, 7)

Traces: with ``AsyncVectorEnv`` each sub-env runs in its own process, so give each its own
``JsonlTracer`` file (e.g. ``trace-{i}.jsonl`` in the i-th env factory) or read the events from
the stacked ``info`` in the main process; one file shared by several processes may interleave.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from precondrl.core.errors import BNValidationError

__all__ = ["MaskedVectorEnv"]


class MaskedVectorEnv(gym.vector.VectorWrapper):
    """Name each sub-env's placement wrapper (``env_index``) and stack their ``action_masks()``.

    Args:
        env: a vector env whose sub-envs are wrapped by a placement (``Observer``, ``Verifier``,
            ``Enforcer``, or a compound one).

    Raises:
        BNValidationError: a sub-env has no placement wrapper inside, or the vector env is neither
            a ``SyncVectorEnv`` nor an ``AsyncVectorEnv`` (under any vector wrappers).
    """

    def __init__(self, env: gym.vector.VectorEnv) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, gym.vector.SyncVectorEnv | gym.vector.AsyncVectorEnv):
            raise BNValidationError(f"MaskedVectorEnv reaches its sub-envs through SyncVectorEnv or AsyncVectorEnv, got "
                                    f"{type(base).__name__}; build the vector env with one of those")
        self._base = base
        try:
            base.get_attr("placement")  # a string: it crosses AsyncVectorEnv's pipes, a BN's lambdas do not
        except AttributeError:
            raise BNValidationError(
                "MaskedVectorEnv needs a placement wrapper (Observer, Verifier, Enforcer, ...) inside every sub-env; "
                "build each sub-env with one, e.g. SyncVectorEnv([lambda: Verifier(make(), bn)] * n)"
            ) from None
        base.set_attr("env_index", list(range(self.num_envs)))

    def action_masks(self) -> np.ndarray:
        """Legal env actions now, one row per sub-env: shape ``(num_envs, n_actions)``, a fresh array."""
        masks: Any = self._base.call("action_masks")
        return np.stack(masks).astype(bool, copy=False)
