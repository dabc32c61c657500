"""Thin adapters: turn any policy into ``policy(obs, mask) -> action`` for the placement wrappers.

The placements live in the env (SV/SE wrappers), so a policy only has to map observations to
actions. :func:`as_policy` accepts

* a callable ``obs -> action`` (or ``(obs, mask) -> action``),
* a stable-baselines3 model (``predict``; sb3-contrib's MaskablePPO also gets ``action_masks``),
* precondrl's own agents (anything with ``act(obs_batch, masks, deterministic=...)``).

Example:
    >>> import numpy as np
    >>> pi = as_policy(lambda obs: 1)
    >>> pi(np.zeros(3), None)
    1
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["as_policy", "Policy"]

Policy = Callable[[Any, "np.ndarray | None"], Any]


def as_policy(obj: Any, *, deterministic: bool = True) -> Policy:
    """Wrap ``obj`` as ``policy(obs, mask_or_None) -> action`` for one observation.

    Raises:
        TypeError: ``obj`` is neither callable nor has ``predict``/``act``.
    """
    if hasattr(obj, "predict") and hasattr(obj, "policy"):  # an SB3 model
        takes_masks = "action_masks" in inspect.signature(obj.predict).parameters

        def sb3(obs: Any, mask: np.ndarray | None) -> Any:
            kw = {"action_masks": mask} if takes_masks and mask is not None else {}
            action, _ = obj.predict(obs, deterministic=deterministic, **kw)
            return action

        return sb3
    if hasattr(obj, "act"):  # precondrl agents act on batches

        def agent(obs: Any, mask: np.ndarray | None) -> Any:
            batch_mask = None if mask is None else np.asarray(mask)[None]
            return obj.act(np.asarray(obs)[None], batch_mask, deterministic=deterministic)[0]

        return agent
    if callable(obj):
        try:  # a second *required* positional parameter receives the mask; `f(obs, deterministic=True)` does not
            params = inspect.signature(obj).parameters.values()
            n = sum(p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is p.empty for p in params)
        except (TypeError, ValueError):
            n = 1
        return obj if n >= 2 else (lambda obs, mask: obj(obs))
    raise TypeError(f"cannot use {type(obj).__name__} as a policy: pass a callable obs -> action, "
                    "an SB3 model or an object with act()")
