"""SAC + HER from stable-baselines3 (or sbx) for goal-conditioned compound-action envs (Fetch).

Every row (baseline, SV, SE, SL) shares :class:`SACHERConfig`; the rows differ only in where the BN
enters (the env wrapper). :class:`SACHERAgent` trains with HER ``future`` goals on ``n_envs`` envs,
evaluates ``is_success`` at the final step of ``eval_episodes`` fresh seeded episodes every
``eval_every`` env steps (:class:`_EvalCallback`, the learning curve in ``metrics.jsonl``) and
checkpoints the model, its replay buffer and the buffer's action log as one commit
(:class:`~precondrl.agents.runio.CheckpointFiles`). A resume reads the buffer's pickle or, without
it, replays the action log (:mod:`precondrl.agents.action_log`).

The algorithm classes carry small hooks (:mod:`precondrl.agents.sac_hooks`: the executed action in
the buffer, uniform random actions, an averaged actor, LayerNorm critics); the config's options
select them, an energy-prioritised HER buffer (:mod:`precondrl.agents.her_energy`), TQC for SAC and
an observation normaliser (SB3 ``VecNormalize``, checkpointed beside the model as
``vecnormalize.pkl``). Each option's meaning is documented on its :class:`SACHERConfig` field.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from precondrl.agents.action_log import (
    ACTION_LOG,
    FINGERPRINT_STRIDE,
    REPLAY_TOLERANCE,
    export_action_log,
    logged_resets,
    replay_action_log,
    write_action_log,
)
from precondrl.agents.base import AgentSpec, steps_from_rows
from precondrl.agents.goal_eval import SUCCESS_RADIUS, actor_in_use, evaluate_success
from precondrl.agents.runio import CheckpointFiles, checkpoint_error, recover_checkpoint, truncate_metrics, write_metrics_row
from precondrl.agents.sac_hooks import (
    ExecutedActionMixin,
    ExecutedActionSAC,
    LayerNormCriticPolicy,
    PolicyAverageMixin,
    RandomActionMixin,
    sac_class,
)
from precondrl.core.errors import CheckpointError

__all__ = ["ACTION_LOG", "FINGERPRINT_STRIDE", "REPLAY_TOLERANCE", "SUCCESS_RADIUS", "ExecutedActionMixin",
           "ExecutedActionSAC", "LayerNormCriticPolicy", "PolicyAverageMixin", "RandomActionMixin", "SACHERAgent",
           "SACHERConfig", "SPEC", "build", "evaluate_success", "export_action_log", "sac_class"]

_write_action_log = write_action_log  # the name scripts written against this module use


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


def _purge_tensorboard(model: Any, step: int) -> None:
    """Hide the TensorBoard events an interrupted session logged at or after ``step``.

    This is what ``SummaryWriter(purge_step=...)`` does; SB3 opens its writer without one.
    """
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
            write_metrics_row(row, self.fh)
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

    checkpoint = "checkpoint.zip"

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
        self.session_steps = 0  # env steps the last learn() trained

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
        """Write the model, its replay buffer, action log (and normaliser, and ``on_save``'s files) as one checkpoint.

        All of them are written or, if the process dies before the commit, none
        (:class:`~precondrl.agents.runio.CheckpointFiles`), so a model never resumes with another step's buffer.

        Raises:
            CheckpointError: there is no run directory.
        """
        if self.run is None:
            raise CheckpointError("save_checkpoint needs a run directory: pass one to learn()")
        files = CheckpointFiles(self.run)
        files.write(self.run / "checkpoint.zip", self.model.save)
        files.write(self.run / "replay_buffer.pkl", self.model.save_replay_buffer)
        log, n = self.run / ACTION_LOG, self._stored()
        if n is None:  # overwritten transitions cannot be replayed
            files.remove(log)
        else:
            files.write(log, lambda tmp: write_action_log(tmp, self.model.replay_buffer, n, self._resets))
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
        if self.obs_norm is not None:
            raise CheckpointError("a normalize_obs=True run resumes only from replay_buffer.pkl (replaying the "
                                  "action log would also have to rebuild the normaliser's statistics)")
        self._resets = replay_action_log(self.model, self.venv, path, self.run)

    def load(self, path: str | Path) -> None:
        """Load the model from a ``checkpoint.zip`` (finishing an interrupted commit first; the normaliser too).

        Raises:
            CheckpointError: the checkpoint is missing or cannot be read.
        """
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
        """Train to ``total_steps`` (from the run's checkpoint with ``resume``); returns the evaluation rows.

        Args:
            run_dir: the run directory (``metrics.jsonl``, checkpoints, ``tb/``); None writes nothing.
            resume: continue from ``run_dir``'s checkpoint, replay buffer (or action log) and metrics.
            progress: show SB3's progress bar.

        Raises:
            CheckpointError: ``resume`` without a run directory, or with a checkpoint, buffer or log
                that is missing or cannot be read.
        """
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
                self._resets = [*logged_resets(log, pos), pos]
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
        self.session_steps = steps_from_rows(rows)
        return rows

    def save(self, path: str | Path) -> None:
        """Write the checkpoint into ``path``'s directory (model, buffer, action log: :meth:`save_checkpoint`)."""
        self.run = Path(path).parent
        self.save_checkpoint()

    def act(self, obs: Any, masks: np.ndarray | None = None, deterministic: bool = True) -> np.ndarray:
        """The (averaged) actor's action for ``obs``, normalised as in training.

        Raises:
            ValueError: ``masks`` given (the action is continuous: a wrapper enforces the BN).
        """
        if masks is not None:
            raise ValueError("SAC acts in a continuous box: action masks do not apply (the env's wrapper gates it)")
        if self.obs_norm is not None:
            obs = self.obs_norm.normalize_obs(obs)
        with actor_in_use(self.model, True):
            action, _ = self.model.predict(obs, deterministic=deterministic)
        return np.asarray(action)

    def config_dict(self) -> dict[str, Any]:
        """The config as ``config.json`` holds it (``net_arch`` as a list)."""
        d = asdict(self.cfg)
        d["net_arch"] = list(self.cfg.net_arch)
        return d


def build(make_env: Callable[[], gym.Env[Any, Any]], config: Any, *, seed: int, steps: int, **extras: Any) -> SACHERAgent:
    """SAC + HER on ``make_env`` with the run's config dict (``seed`` and the budget are in it already)."""
    return SACHERAgent(make_env, SACHERConfig(**{**config, "net_arch": tuple(config["net_arch"])}))


SPEC = AgentSpec("sac_her", SACHERConfig, SACHERAgent.checkpoint, build=build)
"""SAC + HER as the experiments see it (Fetch's agent)."""
