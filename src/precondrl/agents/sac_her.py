"""SAC + HER from stable-baselines3 for goal-conditioned compound-action envs (Fetch).

Every variant (baseline, SV, SE, SL) shares :class:`SACHERConfig`; the rows differ only in where
the BN enters (the env wrapper). Two small hooks, no copied methods:

* :class:`ExecutedActionSAC` overrides SB3's ``_store_transition`` so the replay buffer holds the
  action the env executed (``info["precond"]["executed_action"]``) whenever it has the policy's
  own shape: a wrapper that overrides a dimension the policy chose (a mask on a 4-D policy's
  gripper) must not leave the sampled value in the buffer. When the policy's action is narrower
  than the env's (SE, SL: 3-D motion), the buffer keeps the policy's own action and the slot is
  part of the env's dynamics.
* ``backend="sbx"`` runs the same algorithm from sbx-rl (SB3's API on JAX; same HER buffer, same
  hook): its jitted update runs ``gradient_steps`` steps in one call, which is where the speed comes
  from (``train_freq = gradient_steps = 16`` keeps one gradient step per env step).
* ``normalize_obs=True`` wraps the vector env in SB3's ``VecNormalize`` (observation and goals,
  running mean/std, clipped at 5, the HER baselines' normaliser): the buffer keeps raw
  observations, HER relabels them and normalises each sampled batch; evaluation normalises with the
  frozen statistics, which are checkpointed beside the model (``vecnormalize.pkl``).
* ``random_eps`` (default 0): with that probability per env step the action is uniform in the
  action box, as in the HER baselines' DDPG; :class:`RandomActionMixin` overrides SB3's
  ``_sample_action`` hook, so the buffer stores the random action actually taken. ``random_hold``
  > 1 holds each random action for a random number of steps (temporally extended exploration).
  Both are BN-free and apply to every row alike.
* ``policy_ema`` (default 0: off): :class:`PolicyAverageMixin` keeps a Polyak average of the
  actor's weights (decay ``policy_ema`` per gradient step) after each ``train`` call, and every
  evaluation and :meth:`SACHERAgent.act` use it. Training is unchanged (exploration still samples
  from the live actor), so the same seed gives the same trajectory with and without it; the curve
  then also records the live actor's success (``success_eval_raw``). Why: a Fetch policy at lr 1e-3
  can swing between 10 % and 99 % success from one 16-step update burst to the next, and a single
  final snapshot is a lottery.
* ``algo="tqc"`` swaps SAC for TQC (truncated quantile critics; sbx's or sb3-contrib's) behind
  the same hooks, buffer and schedule: the critic change the RL zoo uses on Fetch.
* ``her_priority="energy"`` replays episodes in proportion to the cube's trajectory energy
  (:mod:`precondrl.agents.her_energy`, EBP; ``energy_clip`` 0.5), ``"energy_rank"`` by its rank,
  instead of uniformly: a BN-free change of the replay that applies to every row alike.
* Checkpoints hold the whole replay buffer (``replay_buffer.pkl``, 60-170 MB at 300k steps) and,
  beside it, the **action log** (``replay_actions.npz``, about 5 MB at 300k steps): the buffer's
  actions, the positions where a resume from the pickle reset the env, a digest of the rest and a
  fingerprint (every 5th next observation, float32). The env is deterministic given its seeds and
  the actions, so ``learn(resume=True)`` without the pickle rebuilds the buffer by replaying the
  log through a fresh env, resetting it (seeded, as a resume does) where the log says, and goes on
  from the env state the replay ends in. The replay must match the digest or, where another CPU
  changes only the last bits, the fingerprint to ``REPLAY_TOLERANCE`` (else a
  :class:`CheckpointError`); ``replay_check.json`` records which. The log is small enough to
  commit, so a run can go on in a later checkout (``benchmarks/snapshot_run.sh``). Not for SL: its
  gripper comes from a head that changes as it learns, so its replay fails the check (resume it
  from the pickle).
* :class:`_EvalCallback` evaluates ``is_success`` at the final step of ``eval_episodes`` fresh
  episodes every ``eval_every`` env steps and writes the learning curve to ``metrics.jsonl``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import gymnasium as gym
import numpy as np
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.sac.policies import MultiInputPolicy

from precondrl.agents.runio import CheckpointFiles, atomic_write, checkpoint_error, recover_checkpoint, truncate_metrics
from precondrl.core.errors import CheckpointError

ACTION_LOG = "replay_actions.npz"
REPLAY_TOLERANCE = 1e-5  # how far a replayed observation may be from the logged one: float noise, not drift
FINGERPRINT_STRIDE = 5  # the log keeps every 5th next observation

__all__ = ["ACTION_LOG", "ExecutedActionMixin", "ExecutedActionSAC", "PolicyAverageMixin", "RandomActionMixin",
           "SACHERAgent", "SACHERConfig", "evaluate_success", "export_action_log", "sac_class"]


SACBackend = Literal["sb3", "sbx"]
"""Which implementation runs the algorithm: stable-baselines3 (torch) or sbx-rl (SB3's API on JAX)."""
SACAlgo = Literal["sac", "tqc"]
"""The off-policy algorithm: SAC, or TQC (SAC with truncated quantile critics)."""
HERPriority = Literal["uniform", "energy", "energy_rank"]
"""How HER picks the episodes it replays: uniformly, or by trajectory energy (EBP) or its rank."""


@dataclass
class SACHERConfig:
    """Shared SAC+HER hyper-parameters (all saved to the run's ``config.json``).

    Step counts are env steps summed over the ``n_envs`` envs (SB3's ``num_timesteps``) unless a
    field says otherwise.
    """

    total_steps: int = 300_000
    """Training length in env steps (>= 1); also caps the replay's allocation (``min(buffer_size, total_steps)``)."""
    net_arch: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor and of each critic (each >= 1); ``--set net_arch=[512,512,512]``."""
    batch_size: int = 256
    """Transitions per gradient step (>= 1)."""
    learning_rate: float = 1e-3
    """Adam learning rate of the actor, the critics and the entropy coefficient (> 0)."""
    gamma: float = 0.95
    """Discount factor, in [0, 1)."""
    tau: float = 0.05
    """Polyak coefficient of the target critics per gradient step, in (0, 1] (1: hard copy)."""
    buffer_size: int = 1_000_000
    """Replay capacity in transitions (>= 1; capped at ``total_steps``)."""
    learning_starts: int = 1_000
    """Env steps of uniformly random actions before the first gradient step (>= 0)."""
    train_freq: int = 1
    """Vector-env steps (each steps all ``n_envs`` envs) between training phases (>= 1)."""
    gradient_steps: int = 1
    """Gradient steps per training phase (>= 1); with ``backend="sbx"`` they run as one jitted call."""
    n_sampled_goal: int = 4
    """HER ``future`` relabelling: virtual goals per real one (>= 0), so a sampled transition's goal is
    relabelled with probability ``n / (n + 1)``."""
    ent_coef: str | float = "auto"
    """Entropy coefficient: ``"auto"`` learns it (from 1.0) towards the target entropy ``-dim(action)``,
    ``"auto_X"`` learns it from ``X``, a number > 0 fixes it (``--set ent_coef=0.1``)."""
    n_envs: int = 1
    """Envs stepped in turn in this process (SB3 ``DummyVecEnv``, >= 1); SL needs 1 (one P_psi per env)."""
    eval_every: int = 10_000
    """Env steps between evaluations, each a row of ``metrics.jsonl`` (>= 1)."""
    eval_episodes: int = 100
    """Fresh seeded episodes per evaluation; success is ``is_success`` at each one's final step (>= 1)."""
    torch_threads: int = 1
    """torch's thread count (>= 1); with ``backend="sbx"`` and 1, XLA is kept to one thread too (unless
    ``XLA_FLAGS`` is set)."""
    checkpoint_every: int = 20_000
    """Env steps between checkpoints (model, replay buffer, action log; >= 1; only with a run directory, and
    the end of training always writes one)."""
    seed: int = 0
    """Seeds the algorithm (weights, sampling), the training envs (``seed * 10000`` on), the random-action
    stream and EBP's episode sampling."""
    backend: SACBackend = "sb3"
    """``"sb3"``: stable-baselines3 on torch; ``"sbx"``: the same algorithm, buffer and hooks from sbx-rl on JAX."""
    normalize_obs: bool = False
    """Normalise observations and goals by running mean/std (SB3 ``VecNormalize``, clipped at 5); the buffer
    keeps raw observations and evaluation uses the frozen statistics."""
    random_eps: float = 0.0
    """Probability in [0, 1] per env step of replacing the policy's action by a uniform one in the action box
    (the buffer stores the random action; 0: off)."""
    random_hold: int = 1
    """A random action, once drawn, is held for a uniform 1..``random_hold`` env steps (>= 1; 1: a fresh draw
    per step); a hold ends with its episode."""
    policy_ema: float = 0.0
    """Decay in [0, 1) per gradient step of a Polyak average of the actor's weights that evaluation and
    ``act`` use (0: off); training and exploration are unchanged."""
    critic_layer_norm: bool = False
    """A LayerNorm after each hidden layer of the critics, before its activation (against Q divergence);
    ``algo="tqc"`` needs ``backend="sbx"`` for it."""
    algo: SACAlgo = "sac"
    """``"sac"``, or ``"tqc"``: SAC with truncated quantile critics (Kuznetsov et al. 2020; sbx's, or
    sb3-contrib's on ``backend="sb3"``) behind the same hooks, buffer and schedule."""
    her_priority: HERPriority = "uniform"
    """Episode replay of HER: ``"uniform"``; ``"energy"``: in proportion to the object's trajectory energy
    (EBP, :mod:`precondrl.agents.her_energy`); ``"energy_rank"``: in proportion to its rank."""
    energy_clip: float = 0.5
    """EBP's cap (> 0) on one transition's energy increase; used only when ``her_priority`` is not ``"uniform"``."""

    def __post_init__(self) -> None:
        """Check the string options and ranges.

        Raises:
            ValueError: an unknown ``backend``, ``algo`` or ``her_priority`` (the message names the options), an
                option pair that does not combine, or an out-of-range ``random_eps``, ``random_hold`` or ``policy_ema``.
        """
        if self.backend not in get_args(SACBackend):
            raise ValueError(f"backend must be 'sb3' or 'sbx', got {self.backend!r}")
        if self.algo not in get_args(SACAlgo):
            raise ValueError(f"algo must be 'sac' or 'tqc', got {self.algo!r}")
        if self.algo == "tqc" and self.backend == "sb3" and self.critic_layer_norm:
            raise ValueError("critic_layer_norm with algo='tqc' needs backend='sbx' (sb3-contrib's TQC critic has no "
                             "LayerNorm option); set backend='sbx' or critic_layer_norm=false")
        if self.her_priority not in get_args(HERPriority):
            raise ValueError(f"her_priority must be 'uniform', 'energy' or 'energy_rank', got {self.her_priority!r}")
        if not 0.0 <= self.random_eps <= 1.0:
            raise ValueError(f"random_eps is a probability in [0, 1], got {self.random_eps!r}")
        if not isinstance(self.random_hold, int) or self.random_hold < 1:
            raise ValueError(f"random_hold is a number of steps >= 1 (1: no holding), got {self.random_hold!r}")
        if not 0.0 <= self.policy_ema < 1.0:
            raise ValueError(f"policy_ema is a decay in [0, 1) (e.g. 0.995; 0 turns it off), got {self.policy_ema!r}")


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
    per-step draw, with the same random stream as before.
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
    """SB3's ``MultiInputPolicy`` whose critics put a LayerNorm after each hidden Linear (before
    its activation), as sbx's ``layer_norm=True`` does; the actor is unchanged."""

    def make_critic(self, features_extractor: Any = None) -> Any:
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


def evaluate_success(model: Any, make_env: Callable[[], gym.Env[Any, Any]], episodes: int, seed: int,
                     deterministic: bool = True, obs_norm: Any = None, averaged: bool = True) -> dict[str, Any]:
    """``is_success`` at each episode's final step, over ``episodes`` seeded episodes, plus trace counts.

    ``success`` lists the episodes' outcomes in seed order (episode k ran on ``seed + k``).

    ``obs_norm``: the training ``VecNormalize`` (if any); its frozen statistics normalise what the model sees.
    ``averaged``: act with the model's averaged actor (:class:`PolicyAverageMixin`) when it keeps one.
    """
    with _actor(model, averaged):
        res = _success(model, make_env, episodes, seed, deterministic, obs_norm)
    return {**res, "deterministic": deterministic, "averaged": averaged and _averages(model)}


def _buffer_digest(buf: Any, n: int) -> str:
    """SHA-256 of the first ``n`` stored transitions (observations, next observations, rewards, flags)."""
    h = hashlib.sha256()
    for part in (buf.observations, buf.next_observations):
        for key in sorted(part):
            h.update(np.ascontiguousarray(part[key][:n]).tobytes())
    for arr in (buf.actions, buf.rewards, buf.dones, buf.timeouts):
        h.update(np.ascontiguousarray(arr[:n]).tobytes())
    return h.hexdigest()


def _write_action_log(path: Path, buf: Any, n: int, resets: list[int] | tuple[int, ...] = ()) -> None:
    """``resets``: buffer positions whose transition began at a seeded env reset that was no episode end.

    Beside the digest the log keeps a fingerprint, every ``FINGERPRINT_STRIDE``-th next observation
    (float32): on another CPU a replay can differ in the last bits (the digest then fails) and still
    follow every logged trajectory, which the fingerprint shows.
    """
    with path.open("wb") as fh:
        np.savez_compressed(fh, actions=buf.actions[:n], digest=np.array(_buffer_digest(buf, n)),
                            resets=np.asarray([r for r in resets if r < n], dtype=np.int64),
                            fingerprint=_fingerprint(buf, n))


def _fingerprint(buf: Any, n: int) -> np.ndarray:
    rows = np.unique(np.r_[np.arange(FINGERPRINT_STRIDE - 1, n, FINGERPRINT_STRIDE), max(n - 1, 0)])[:n]
    return np.concatenate([buf.next_observations[k][rows] for k in sorted(buf.next_observations)],
                          axis=-1).astype(np.float32)


def _logged_resets(path: Path, pos: int) -> list[int]:
    """The reset positions an action log holds, before buffer position ``pos`` (none in older logs)."""
    if not path.exists():
        return []
    try:
        with np.load(path) as data:
            return [int(r) for r in data["resets"] if r < pos] if "resets" in data else []
    except Exception:  # noqa: BLE001 (a corrupt log only matters to a replay, which reports it)
        return []


def export_action_log(run_dir: str | Path) -> Path:
    """Write a run's action log from its ``replay_buffer.pkl`` (for checkpoints saved before logs existed).

    The pickle does not say where earlier resumes reset the env: the log assumes none did.

    Example:
        >>> export_action_log("runs/deep-utd2-ln/fetch-pick-place/baseline-s1")  # doctest: +SKIP
    """
    from stable_baselines3.common.save_util import load_from_pkl

    pkl = Path(run_dir) / "replay_buffer.pkl"
    if not pkl.exists():
        raise CheckpointError(f"{str(pkl)!r} does not exist: export_action_log reads a run's replay buffer")
    buf = load_from_pkl(pkl)
    if buf.full:
        raise CheckpointError(f"the replay buffer in {str(pkl)!r} is full: a finished run has nothing to resume, "
                              "and one whose buffer wrapped around cannot be replayed")
    out = pkl.with_name(ACTION_LOG)
    atomic_write(out, lambda tmp: _write_action_log(tmp, buf, int(buf.pos)))
    return out


def _averages(model: Any) -> bool:
    return getattr(model, "ema_params", None) is not None


def _actor(model: Any, averaged: bool) -> Any:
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
        for key, v in info.get("precond", {}).get("episode", {}).items():
            counts[key] = counts.get(key, 0) + int(v)
    env.close()
    out: dict[str, Any] = {"success_rate": float(np.mean(successes)), "episodes": episodes, "trace_counts": counts,
                           "success": [int(x) for x in successes]}
    final = [d for d in distances if d is not None]
    if len(final) == len(distances):  # the paper's success: within 0.02 m of the goal at the episode's end
        from precondrl.domains.fetch import SUCCESS_2CM

        out["final_distance"] = [round(d, 6) for d in final]
        out["success_2cm"] = float(np.mean(np.array(final) < SUCCESS_2CM))
    return out


def _final_distance(env: gym.Env[Any, Any]) -> float | None:
    """The raw goal env's achieved goal to its goal (Fetch: cube to goal, metres); None for another env."""
    raw: Any = env.unwrapped
    goal, get_obs = getattr(raw, "goal", None), getattr(raw, "_get_obs", None)
    if goal is None or get_obs is None:
        return None
    return float(np.linalg.norm(get_obs()["achieved_goal"] - goal))


def _purge_tensorboard(model: Any, step: int) -> None:
    """Hide the TensorBoard events an interrupted session logged at or after ``step`` (what
    ``SummaryWriter(purge_step=...)`` does; SB3 opens its writer without one)."""
    from stable_baselines3.common.logger import TensorBoardOutputFormat

    for fmt in getattr(model.logger, "output_formats", ()):
        if isinstance(fmt, TensorBoardOutputFormat):
            from tensorboard.compat.proto.event_pb2 import Event, SessionLog

            writer: Any = fmt.writer
            writer.file_writer.add_event(Event(step=step, session_log=SessionLog(status=SessionLog.START)))


class _EvalCallback(BaseCallback):
    def __init__(self, agent: SACHERAgent, fh: Any, rows: list[dict[str, Any]]) -> None:
        super().__init__()
        self.agent, self.fh, self.rows = agent, fh, rows
        self.t0 = time.perf_counter()
        self.step0 = 0
        self.next_eval = 0
        self.next_ckpt = 0

    def _on_training_start(self) -> None:
        cfg = self.agent.cfg
        n = self.model.num_timesteps
        self.step0 = n
        self.next_eval = (n // cfg.eval_every + 1) * cfg.eval_every
        self.next_ckpt = (n // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        if n > 0:
            _purge_tensorboard(self.model, n + 1)

    def _on_step(self) -> bool:
        cfg = self.agent.cfg
        n = self.model.num_timesteps
        if n >= self.next_eval:
            self.next_eval += cfg.eval_every
            t = time.perf_counter()
            sps = (n - self.step0) / max(t - self.t0, 1e-9)
            row: dict[str, Any] = {"global_step": n, "sps": round(sps, 1)}
            for name, fn in self.agent.eval_env_fns.items():  # same fresh seeds for every placement
                ev = evaluate_success(self.model, fn, cfg.eval_episodes, seed=2_000_000 + n,
                                      obs_norm=self.agent.obs_norm)
                key = "success_eval" if name == "main" else f"success_eval_{name}"
                row[key] = ev["success_rate"]
                row["trace_counts" if name == "main" else f"trace_counts_{name}"] = ev["trace_counts"]
                if ev["averaged"]:  # the live actor too, on the same episodes
                    row[f"{key}_raw"] = evaluate_success(self.model, fn, cfg.eval_episodes, seed=2_000_000 + n,
                                                         obs_norm=self.agent.obs_norm, averaged=False)["success_rate"]
            row["eval_s"] = round(time.perf_counter() - t, 1)
            self.rows.append(row)
            if self.fh:
                self.fh.write(json.dumps(row) + "\n")
                self.fh.flush()
            self.t0 += time.perf_counter() - t  # evaluation time is not training time
        if self.agent.run is not None and n >= self.next_ckpt:
            self.next_ckpt += cfg.checkpoint_every
            self.agent.save_checkpoint()
        return True


class SACHERAgent:
    """SAC+HER (``future`` goals) on ``make_env()``.

    ``eval_env_fns`` maps names to evaluation-env factories; ``"main"`` (default: ``make_env``) gives
    the curve's ``success_eval``, any other name ``success_eval_<name>`` (e.g. ``sv`` on a baseline).
    """

    def __init__(self, make_env: Callable[[], gym.Env[Any, Any]], config: SACHERConfig,
                 eval_env_fns: dict[str, Callable[[], gym.Env[Any, Any]]] | None = None) -> None:
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        self.cfg = config
        self.make_env = make_env
        self.eval_env_fns = {"main": make_env, **(eval_env_fns or {})}
        self.envs = DummyVecEnv([make_env for _ in range(config.n_envs)])
        self.envs.seed(config.seed * 10_000)
        self.obs_norm: VecNormalize | None = None
        if config.normalize_obs:
            self.obs_norm = VecNormalize(self.envs, norm_obs=True, norm_reward=False, clip_obs=5.0, gamma=config.gamma)
        self.run: Path | None = None
        self.model: Any = None
        self.on_save: Callable[[CheckpointFiles], None] | None = None  # e.g. also save the SL head (in the same commit)
        self.on_resume: Callable[[Path], None] | None = None  # e.g. restore the SL head
        self._resets: list[int] = []  # buffer positions where a resume from the pickle reset the env

    @property
    def venv(self) -> Any:
        """The vector env the model trains on: the normaliser when ``normalize_obs``, else the plain envs."""
        return self.envs if self.obs_norm is None else self.obs_norm

    def _new_model(self) -> Any:
        from stable_baselines3 import HerReplayBuffer

        cfg = self.cfg
        buffer_class: type[Any] = HerReplayBuffer
        buffer_kwargs: dict[str, Any] = {"n_sampled_goal": cfg.n_sampled_goal, "goal_selection_strategy": "future"}
        if cfg.her_priority != "uniform":
            from precondrl.agents.her_energy import EnergyHerReplayBuffer

            buffer_class = EnergyHerReplayBuffer
            buffer_kwargs.update(energy_clip=cfg.energy_clip, priority_seed=cfg.seed,
                                 energy_rank=cfg.her_priority == "energy_rank")
        policy: Any = "MultiInputPolicy"
        policy_kwargs: dict[str, Any] = {"net_arch": list(cfg.net_arch)}
        if cfg.critic_layer_norm:  # sbx has the option; SB3's torch critic gets it from a make_critic hook
            if cfg.backend == "sbx":
                policy_kwargs["layer_norm"] = True
            else:
                policy = LayerNormCriticPolicy
        model = sac_class(cfg.backend, cfg.torch_threads, cfg.algo)(
            policy, self.venv, replay_buffer_class=buffer_class, replay_buffer_kwargs=buffer_kwargs,
            # a buffer larger than the run never fills: don't allocate (and checkpoint) the empty part
            learning_rate=cfg.learning_rate, buffer_size=min(cfg.buffer_size, cfg.total_steps),
            learning_starts=cfg.learning_starts,
            batch_size=cfg.batch_size, tau=cfg.tau, gamma=cfg.gamma, train_freq=cfg.train_freq,
            gradient_steps=cfg.gradient_steps, ent_coef=cfg.ent_coef, seed=cfg.seed, verbose=0,
            policy_kwargs=policy_kwargs,
            tensorboard_log=str(self.run / "tb") if self.run else None,
        )
        model.random_eps, model.eps_rng = cfg.random_eps, np.random.default_rng([cfg.seed, 1])
        model.random_hold = cfg.random_hold
        model.policy_ema = cfg.policy_ema
        return model

    def save_checkpoint(self) -> None:
        """Write the model, its replay buffer, action log (and normaliser, and ``on_save``'s files) as one
        checkpoint: all of them or, if the process dies before the commit, none
        (:class:`~precondrl.agents.runio.CheckpointFiles`), so a model never resumes with another step's buffer."""
        if self.run is None:
            raise CheckpointError("save_checkpoint needs a run directory: pass one to learn()")
        files = CheckpointFiles(self.run)
        files.write(self.run / "checkpoint.zip", self.model.save)
        files.write(self.run / "replay_buffer.pkl", self.model.save_replay_buffer)
        log, n = self.run / ACTION_LOG, self._stored()
        if n is None:  # overwritten transitions cannot be replayed
            files.remove(log)
        else:
            files.write(log, lambda tmp: _write_action_log(tmp, self.model.replay_buffer, n, self._resets))
        if self.obs_norm is not None:
            obs_norm = self.obs_norm
            files.write(self.run / "vecnormalize.pkl", lambda tmp: obs_norm.save(str(tmp)))
        if self.on_save is not None:
            self.on_save(files)
        files.commit()

    def _stored(self) -> int | None:
        """Transitions in the buffer, in the order they were added; ``None`` once it has wrapped around."""
        buf = self.model.replay_buffer
        if not buf.full:
            return int(buf.pos)
        # exactly full (the buffer is sized to the run); a checkpoint taken inside a step counts that step already
        added = self.model.num_timesteps // self.venv.num_envs
        return int(buf.buffer_size) if buf.pos == 0 and added <= buf.buffer_size + 1 else None

    def _replay_action_log(self, path: Path) -> None:
        """Refill the fresh replay buffer by stepping a fresh env through the logged actions."""
        from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

        if self.obs_norm is not None:
            raise CheckpointError("a normalize_obs=True run resumes only from replay_buffer.pkl (replaying the "
                                  "action log would also have to rebuild the normaliser's statistics)")
        try:
            with np.load(path) as data:
                actions, digest = data["actions"], str(data["digest"])
                resets = {int(r) for r in data["resets"]} if "resets" in data else set()
                fingerprint = data["fingerprint"] if "fingerprint" in data else None
        except Exception as e:  # noqa: BLE001
            raise checkpoint_error(path, e, "action log") from e
        model, venv = self.model, self.venv
        want = (venv.num_envs, *model.action_space.shape)
        if actions.shape[1:] != want:
            raise CheckpointError(f"action log {str(path)!r} holds actions of shape {actions.shape[1:]}, this run's "
                                  f"policy acts with {want}: resume with the config the run was trained with")
        model._last_obs = venv.reset()  # noqa: SLF001 (SB3's own rollout state), seeded as at the run's start
        for i, a in enumerate(actions):
            if i in resets:  # what a resume from the pickle did here: cut the episode, reset with the run's seed
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # SB3 warns that it truncates the episode
                    model.replay_buffer.truncate_last_trajectory()
                venv.seed(model.seed)
                model._last_obs = venv.reset()  # noqa: SLF001
            new_obs, rewards, dones, infos = venv.step(model.policy.unscale_action(a))
            # SB3's own store (the mixins' hooks would re-derive what the log already holds as executed)
            OffPolicyAlgorithm._store_transition(model, model.replay_buffer, a, new_obs, rewards, dones, infos)  # noqa: SLF001
        exact = _buffer_digest(model.replay_buffer, len(actions)) == digest
        drift = None if fingerprint is None else float(np.abs(
            _fingerprint(model.replay_buffer, len(actions)) - fingerprint).max(initial=0.0))
        if not exact and (drift is None or drift > REPLAY_TOLERANCE):
            raise CheckpointError(f"replaying {str(path)!r} did not reproduce the recorded transitions ("
                                  + ("a log without a fingerprint" if drift is None else
                                     f"observations up to {drift:.3g} off, more than {REPLAY_TOLERANCE:g}")
                                  + "; another MuJoCo or gymnasium-robotics build, another env config, or a log "
                                  "written before logs recorded where resumes reset the env?): resume from "
                                  "replay_buffer.pkl instead")
        if self.run is not None:  # what a resume from this log rests on
            (self.run / "replay_check.json").write_text(json.dumps(
                {"transitions": len(actions), "resets": sorted(resets), "digest_equal": exact,
                 "max_observation_drift": drift}))
        self._resets = sorted(resets)
        # a checkpoint is taken inside a step, before it is stored: that step is redone
        model.num_timesteps = max(len(actions) * venv.num_envs, model.num_timesteps - venv.num_envs)

    def load(self, path: str | Path) -> None:
        path = Path(path)
        recover_checkpoint(path.parent)  # a checkpoint whose commit was interrupted: finish it first
        if not path.exists():
            raise CheckpointError(f"checkpoint {str(path)!r} does not exist; train first or drop --resume")
        if self.obs_norm is not None:
            self._load_obs_norm(path.parent / "vecnormalize.pkl")
        try:
            self.model = sac_class(self.cfg.backend, self.cfg.torch_threads, self.cfg.algo).load(path, env=self.venv)
        except Exception as e:  # noqa: BLE001
            raise checkpoint_error(path, e) from e

    def _load_obs_norm(self, path: Path) -> None:
        from stable_baselines3.common.vec_env import VecNormalize

        if not path.exists():
            raise CheckpointError(f"{str(path)!r} is missing: a normalize_obs=True checkpoint needs its statistics")
        try:
            self.obs_norm = VecNormalize.load(str(path), self.envs)
        except Exception as e:  # noqa: BLE001
            raise checkpoint_error(path, e, "observation normaliser") from e

    def learn(self, run_dir: str | Path | None = None, *, resume: bool = False,
              progress: bool = False) -> list[dict[str, Any]]:
        self.run = Path(run_dir) if run_dir is not None else None
        if self.run is not None:
            self.run.mkdir(parents=True, exist_ok=True)
        if resume:
            if self.run is None:
                raise CheckpointError("resume needs a run directory")
            self.load(self.run / "checkpoint.zip")
            buf, log = self.run / "replay_buffer.pkl", self.run / ACTION_LOG
            if buf.exists():
                try:
                    self.model.load_replay_buffer(buf)
                except Exception as e:  # noqa: BLE001
                    raise checkpoint_error(buf, e, "replay buffer") from e
                # SB3 cuts the buffer's last episode and training resets the env (seeded): log where
                pos = int(self.model.replay_buffer.pos)
                self._resets = [*_logged_resets(log, pos), pos]
            elif log.exists():
                self._replay_action_log(log)
            else:
                raise CheckpointError(f"{str(buf)!r} is missing: an off-policy run resumes with its replay buffer "
                                      f"or its action log ({ACTION_LOG}); restore one or train from scratch "
                                      "without --resume")
            if self.on_resume is not None:
                self.on_resume(self.run)
            truncate_metrics(self.run / "metrics.jsonl", int(self.model.num_timesteps))
        else:
            self.model, self._resets = self._new_model(), []
        rows: list[dict[str, Any]] = []
        fh = (self.run / "metrics.jsonl").open("a") if self.run else None
        remaining = max(0, self.cfg.total_steps - int(self.model.num_timesteps))
        self.model.learn(remaining, callback=_EvalCallback(self, fh, rows), reset_num_timesteps=not resume,
                         progress_bar=progress)
        if self.run is not None:
            self.save_checkpoint()
        if fh:
            fh.close()
        return rows

    def act(self, obs: Any, deterministic: bool = True) -> np.ndarray:
        if self.obs_norm is not None:
            obs = self.obs_norm.normalize_obs(obs)
        with _actor(self.model, True):
            action, _ = self.model.predict(obs, deterministic=deterministic)
        return np.asarray(action)

    def config_dict(self) -> dict[str, Any]:
        d = asdict(self.cfg)
        d["net_arch"] = list(self.cfg.net_arch)
        return d
