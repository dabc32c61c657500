"""One Fetch episode step by step, as ``evaluate_success`` runs it (deterministic, the averaged actor), for the scripts here."""
from collections.abc import Iterator
from typing import Any

import numpy as np

from precondrl.agents.goal_eval import actor_in_use


def episode_steps(agent: Any, env: Any, seed: int) -> Iterator[tuple[Any, np.ndarray, Any, dict[str, Any]]]:
    """Per step of the episode reset with ``seed``: (obs, the policy's action, next obs, info)."""
    obs, _ = env.reset(seed=seed)
    done = False
    with actor_in_use(agent.model, True):
        while not done:
            a, _ = agent.model.predict(agent.obs_norm.normalize_obs(obs) if agent.obs_norm else obs, deterministic=True)
            nxt, _, term, trunc, info = env.step(a)
            yield obs, a, nxt, info
            obs, done = nxt, term or trunc
