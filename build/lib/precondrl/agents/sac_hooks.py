"""The hooks SAC+HER's algorithm classes carry, applied to SB3's or sbx's SAC and TQC alike.

* :class:`ExecutedActionMixin` overrides SB3's ``_store_transition`` so the replay buffer holds the
  action the env executed (``info["precond"]["executed_action"]``) whenever it has the policy's
  own shape: a wrapper that overrides a dimension the policy chose (a mask on a 4-D policy's
  gripper) must not leave the sampled value in the buffer. When the policy's action is narrower
  than the env's (SE, SL: 3-D motion), the buffer keeps the policy's own action and the slot is
  part of the env's dynamics.
* :class:`RandomActionMixin` overrides ``_sample_action``: with probability ``random_eps`` per env
  step the action is uniform in the action box (held for up to ``random_hold`` steps), and the
  buffer stores the random action actually taken.
* :class:`PolicyAverageMixin` keeps a Polyak average of the actor's weights after each ``train``
  call; evaluation and acting swap it in (:meth:`PolicyAverageMixin.averaged_actor`), training and
  exploration use the live actor.
* :class:`LayerNormCriticPolicy`: SB3's torch critics with a LayerNorm after each hidden layer.

:func:`sac_class` returns the hooked class of a backend (``sb3``: torch; ``sbx``: JAX, whose jitted
update runs ``gradient_steps`` steps in one call) and algorithm (``sac`` or ``tqc``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from stable_baselines3 import SAC
from stable_baselines3.sac.policies import MultiInputPolicy

__all__ = ["ExecutedActionMixin", "ExecutedActionSAC", "LayerNormCriticPolicy", "PolicyAverageMixin", "RandomActionMixin",
           "sac_class"]


class ExecutedActionMixin:
    """Make an SB3-API off-policy algorithm store the executed action when a wrapper changed the policy's dims."""

    policy: Any

    def _store_transition(self, replay_buffer: Any, buffer_action: np.ndarray, new_obs: Any, reward: np.ndarray,
                          dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        executed = [info.get("precond", {}).get("executed_action") for info in infos]
        if all(e is not None for e in executed):
            ex = np.stack([np.asarray(e, dtype=np.float32) for e in executed])
            if ex.shape == buffer_action.shape:
                buffer_action = self.policy.scale_action(ex)
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)  # type: ignore[misc]


class RandomActionMixin:
    """With probability ``random_eps`` per env step, replace the sampled action by a uniform one.

    Set ``random_eps``, ``random_hold`` and ``eps_rng`` (a seeded ``np.random.Generator``) on the
    model; all are saved with it, so a resumed run continues the same random stream. With
    ``random_hold`` = k > 1 a random action, once drawn, is held for a duration drawn uniformly from
    1..k steps (no new random action while it lasts; it ends with the episode): temporally
    extended epsilon-greedy (Dabney et al. 2021, here with uniform instead of zeta durations), so
    that random closing-and-lifting is a segment, not k independent coin flips. k = 1 is the
    per-step draw.
    """

    policy: Any
    random_eps: float = 0.0
    random_hold: int = 1
    eps_rng: np.random.Generator | None = None
    _hold_left: np.ndarray | None = None  # steps the current random segment still runs, per env
    _hold_action: np.ndarray | None = None

    def _sample_action(self, learning_starts: int, action_noise: Any = None,
                       n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        action, buffer_action = super()._sample_action(learning_starts, action_noise, n_envs)  # type: ignore[misc]
        if self.random_eps <= 0 or self.eps_rng is None:
            return action, buffer_action
        if self._hold_left is None or self._hold_action is None:
            self._hold_left = np.zeros(n_envs, dtype=np.int64)
            self._hold_action = np.zeros_like(buffer_action)
        held = self._hold_left > 0
        pick = (self.eps_rng.random(n_envs) < self.random_eps) & ~held
        if pick.any():  # a new segment starts: its action, and (k > 1) its length counting this step
            uniform = self.eps_rng.uniform(-1.0, 1.0, size=buffer_action.shape).astype(buffer_action.dtype)
            self._hold_action = np.where(pick[:, None], uniform, self._hold_action)
            if self.random_hold > 1:
                duration = self.eps_rng.integers(1, self.random_hold + 1, size=n_envs)
                self._hold_left = np.where(pick, duration, self._hold_left)
        random = pick | held
        if random.any():
            buffer_action = np.where(random[:, None], self._hold_action, buffer_action)
            self._hold_left = np.maximum(self._hold_left - 1, 0)
            action = self.policy.unscale_action(buffer_action)
        return action, buffer_action

    def _store_transition(self, replay_buffer: Any, buffer_action: np.ndarray, new_obs: Any, reward: np.ndarray,
                          dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        if self._hold_left is not None:
            self._hold_left = np.where(dones, 0, self._hold_left)  # a random segment ends with its episode
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)  # type: ignore[misc]


class PolicyAverageMixin:
    """Keep a Polyak average of the actor's weights; :meth:`averaged_actor` swaps it in.

    Set ``policy_ema`` (decay per gradient step, 0 = off) on the model; the average (``ema_params``,
    numpy arrays) is saved with it. A backend mixin (``_TorchActorWeights``, ``_JaxActorWeights``)
    supplies the two weight accessors.
    """

    policy_ema: float = 0.0
    ema_params: list[np.ndarray] | None = None
    _actor_weights: Callable[[], list[np.ndarray]]
    _set_actor_weights: Callable[[list[np.ndarray]], None]

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:  # SB3 SAC.train's signature
        """The algorithm's own ``train``, then one blend of the average per gradient step."""
        super().train(gradient_steps, batch_size)  # type: ignore[misc]
        if self.policy_ema <= 0:
            return
        live = self._actor_weights()
        if self.ema_params is None:
            self.ema_params = live
            return
        d = self.policy_ema ** gradient_steps  # one blend per call, as gradient_steps blends of policy_ema
        self.ema_params = [d * e + (1 - d) * w for e, w in zip(self.ema_params, live, strict=True)]

    @contextmanager
    def averaged_actor(self) -> Iterator[None]:
        """Act with the averaged weights inside the block (the live ones when there is no average yet)."""
        if self.ema_params is None:
            yield
            return
        live = self._actor_weights()
        self._set_actor_weights(self.ema_params)
        try:
            yield
        finally:
            self._set_actor_weights(live)


class LayerNormCriticPolicy(MultiInputPolicy):
    """SB3's ``MultiInputPolicy`` whose critics put a LayerNorm after each hidden Linear.

    The LayerNorm comes before the activation, as sbx's ``layer_norm=True`` puts it; the actor is unchanged.
    """

    def make_critic(self, features_extractor: Any = None) -> Any:
        """SB3's critic with each Q network rebuilt with the LayerNorms."""
        from torch import nn

        critic = super().make_critic(features_extractor)
        for idx, q_net in enumerate(critic.q_networks):
            *hidden, out = q_net.children()  # the last module is the Q output layer: no LayerNorm after it
            layers: list[nn.Module] = []
            for m in hidden:
                layers += [m, nn.LayerNorm(m.out_features)] if isinstance(m, nn.Linear) else [m]
            critic.q_networks[idx] = nn.Sequential(*layers, out).to(self.device)
            critic.add_module(f"qf{idx}", critic.q_networks[idx])
        return critic


class _TorchActorWeights:
    actor: Any

    def _actor_weights(self) -> list[np.ndarray]:
        return [p.detach().cpu().numpy().copy() for p in self.actor.state_dict().values()]

    def _set_actor_weights(self, weights: list[np.ndarray]) -> None:
        import torch

        keys = list(self.actor.state_dict())
        self.actor.load_state_dict({k: torch.as_tensor(w) for k, w in zip(keys, weights, strict=True)})


class _JaxActorWeights:
    policy: Any

    def _actor_weights(self) -> list[np.ndarray]:
        import jax

        return [np.array(w) for w in jax.tree_util.tree_leaves(self.policy.actor_state.params)]

    def _set_actor_weights(self, weights: list[np.ndarray]) -> None:
        import jax

        state = self.policy.actor_state
        tree = jax.tree_util.tree_structure(state.params)
        self.policy.actor_state = state.replace(params=jax.tree_util.tree_unflatten(tree, list(weights)))


class ExecutedActionSAC(ExecutedActionMixin, RandomActionMixin, _TorchActorWeights, PolicyAverageMixin, SAC):
    """SB3 SAC whose replay buffer stores the executed action (it can explore uniformly and average its actor)."""


def _with_hooks(base: type[Any], weights: type[Any]) -> type[Any]:
    """``base`` (an SB3-API SAC or TQC) with the executed-action, random-action and actor-average hooks."""
    prefix = "SBX" if base.__module__.startswith("sbx") else ""
    return type(f"ExecutedAction{prefix}{base.__name__}",
                (ExecutedActionMixin, RandomActionMixin, weights, PolicyAverageMixin, base), {})


def sac_class(backend: str, threads: int = 1, algo: str = "sac") -> type[Any]:
    """The SAC (or TQC) class of a backend, with :class:`ExecutedActionMixin` applied.

    Sets torch's thread count to ``threads``. For ``sbx`` with ``threads == 1`` XLA is kept to one
    thread too, unless ``XLA_FLAGS`` is already set; this only takes effect if JAX has not been
    initialised yet in the process.
    """
    import torch

    torch.set_num_threads(threads)
    if backend == "sb3":
        if algo == "sac":
            return ExecutedActionSAC
        try:
            from sb3_contrib import TQC
        except ImportError as e:
            raise ImportError("algo='tqc' on backend='sb3' needs sb3-contrib: pip install 'precondrl[train]'") from e
        return _with_hooks(TQC, _TorchActorWeights)
    if threads == 1:
        os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    try:
        import sbx
    except ImportError as e:
        raise ImportError("backend='sbx' needs the sbx-rl package: pip install 'precondrl[fast]'") from e
    return _with_hooks(sbx.TQC if algo == "tqc" else sbx.SAC, _JaxActorWeights)
