"""stable-baselines3 glue: the sb3-contrib MaskablePPO peer row (blocking only, no auto-fire).

MaskablePPO reads ``action_masks()`` through the VecEnv (``env_method``), which in SB3 2.x
resolves attributes with ``get_wrapper_attr``; our :class:`~precondrl.placements.Observer`
provides the method, so the BN's mask needs no extra wrapper.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from precondrl.agents.base import AgentSpec, steps_from_rows
from precondrl.agents.ppo_rnd import PPORNDConfig
from precondrl.agents.runio import atomic_write, checkpoint_error, truncate_metrics, write_metrics_row
from precondrl.core.errors import CheckpointError

__all__ = ["FIXED_CONFIG", "SPEC", "MaskablePPOAgent", "MaskablePPOConfig", "build"]


@dataclass(frozen=True)
class MaskablePPOConfig:
    """The hyper-parameters :class:`MaskablePPOAgent` gives sb3-contrib's MaskablePPO (fixed: ``--set`` does not reach them)."""

    hidden: int = 128
    """Width of each of the two hidden layers of the policy and value MLPs."""
    n_envs: int = 16
    """Envs stepped in turn (a ``DummyVecEnv``), as PPO + RND's 16."""
    n_steps: int = 128
    """Env steps per env in one rollout (16 x 128 = 2,048 per update)."""
    batch_size: int = 512
    """Minibatch size of the PPO update."""
    n_epochs: int = 4
    """Passes over a rollout per update."""
    learning_rate: float = 2.5e-4
    """Adam's learning rate (constant)."""
    gamma: float = 0.999
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE's lambda."""
    ent_coef: float = 0.01
    """Entropy bonus coefficient."""
    clip_range: float = 0.2
    """PPO's clipping range of the probability ratio."""


FIXED_CONFIG = MaskablePPOConfig()
"""What every MaskablePPO run trains with (``precondrl config ENV --agent maskable_ppo`` lists it)."""


class MaskablePPOAgent:
    """sb3-contrib MaskablePPO with hyper-parameters matched to our PPO loop (16 envs x 128 steps).

    Args:
        make_env: builds one env that offers ``action_masks()``.
        seed: seeds the algorithm and the envs (``seed * 10000`` on).
        hidden: width of the policy and value MLPs (two layers).
        n_envs: envs stepped in turn.
        total_steps: the training budget of :meth:`learn` (env steps).
    """

    checkpoint = "checkpoint.zip"

    def __init__(self, make_env: Callable[[], gym.Env[Any, Any]], seed: int = 0, hidden: int = FIXED_CONFIG.hidden,
                 n_envs: int = FIXED_CONFIG.n_envs, total_steps: int = 500_000) -> None:
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv

        self.make_env = make_env
        self.seed = seed
        self.hidden = hidden
        self.venv = DummyVecEnv([lambda: Monitor(make_env()) for _ in range(n_envs)])
        self.venv.seed(seed * 10_000)
        self.model: Any = None
        self.total_steps = int(total_steps)
        self.session_steps = 0  # env steps the last learn() trained

    def _new_model(self, tb: str | None) -> Any:
        from sb3_contrib import MaskablePPO

        c = FIXED_CONFIG
        return MaskablePPO(
            "MlpPolicy", self.venv, n_steps=c.n_steps, batch_size=c.batch_size, n_epochs=c.n_epochs,
            learning_rate=c.learning_rate, gamma=c.gamma, gae_lambda=c.gae_lambda, ent_coef=c.ent_coef,
            clip_range=c.clip_range, seed=self.seed, tensorboard_log=tb, verbose=0,
            policy_kwargs={"net_arch": [self.hidden, self.hidden]},
        )

    def learn(self, run_dir: str | Path | None = None, *, resume: bool = False,
              progress: bool = False) -> list[dict[str, Any]]:
        """Train MaskablePPO to ``total_steps`` (from the run's checkpoint with ``resume``); returns the metric rows.

        Raises:
            CheckpointError: ``resume`` without a checkpoint, or with one that cannot be read.
        """
        from sb3_contrib import MaskablePPO
        from stable_baselines3.common.callbacks import BaseCallback

        run = Path(run_dir) if run_dir is not None else None
        ckpt = run / "checkpoint.zip" if run else None
        if resume:
            if ckpt is None or not ckpt.exists():
                raise CheckpointError(f"checkpoint {ckpt} does not exist; train first or drop --resume")
            try:
                self.model = MaskablePPO.load(ckpt, env=self.venv)
            except Exception as e:  # noqa: BLE001
                raise checkpoint_error(ckpt, e) from e
            truncate_metrics(ckpt.parent / "metrics.jsonl", int(self.model.num_timesteps))  # rows after it: redone
        else:
            self.model = self._new_model(str(run / "tb") if run else None)
        rows: list[dict[str, Any]] = []
        fh = (run / "metrics.jsonl").open("a") if run else None

        class _Log(BaseCallback):
            def _on_rollout_end(inner) -> None:
                eps = list(inner.model.ep_info_buffer or ())
                row = {"global_step": int(inner.model.num_timesteps),
                       "success_recent": float(np.mean([e["r"] > 0 for e in eps])) if eps else float("nan"),
                       "return_recent": float(np.mean([e["r"] for e in eps])) if eps else float("nan")}
                rows.append(row)
                write_metrics_row(row, fh)
                if ckpt is not None and len(rows) % 25 == 0:
                    atomic_write(ckpt, inner.model.save)

            def _on_step(inner) -> bool:
                return True

        remaining = max(0, self.total_steps - int(self.model.num_timesteps))
        self.model.learn(remaining, callback=_Log(), reset_num_timesteps=not resume, progress_bar=progress)
        if ckpt is not None:
            atomic_write(ckpt, self.model.save)
        if fh:
            fh.close()
        self.session_steps = steps_from_rows(rows)
        return rows

    def save(self, path: str | Path) -> None:
        """Write the model to ``path`` atomically."""
        atomic_write(Path(path), self.model.save)

    def load(self, path: str | Path) -> None:
        """Load a ``checkpoint.zip``.

        Raises:
            CheckpointError: it does not exist or cannot be read.
        """
        from sb3_contrib import MaskablePPO

        if not Path(path).exists():
            raise CheckpointError(f"checkpoint {str(path)!r} does not exist; train first")
        try:
            self.model = MaskablePPO.load(path)
        except Exception as e:  # noqa: BLE001
            raise checkpoint_error(Path(path), e) from e

    def act(self, obs: np.ndarray, masks: np.ndarray | None = None, deterministic: bool = False,
            u: np.ndarray | None = None) -> np.ndarray:
        """Actions for a batch of observations, within ``masks`` when given (sb3's own sampler: ``u`` is not used)."""
        actions, _ = self.model.predict(obs, action_masks=masks, deterministic=deterministic)
        return np.asarray(actions)


def build(make_env: Callable[[], gym.Env[Any, Any]], config: Any, *, seed: int, steps: int, **extras: Any) -> MaskablePPOAgent:
    """MaskablePPO on ``make_env`` (its hyper-parameters are fixed, matched to PPO + RND's)."""
    return MaskablePPOAgent(make_env, seed=seed, total_steps=steps)


SPEC = AgentSpec("maskable_ppo", PPORNDConfig, MaskablePPOAgent.checkpoint, method="maskable_ppo", build=build,
                 uses_masks=True)
"""The sb3-contrib MaskablePPO peer row (``--agent maskable_ppo``; its run records PPO + RND's config beside it)."""
