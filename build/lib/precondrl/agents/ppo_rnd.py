"""PPO + RND (Burda et al. 2019) in one loop you can read top to bottom (CleanRL style).

:meth:`PPORND.learn` alternates a rollout (:mod:`precondrl.agents.rollouts`), its advantages and a
PPO update. RND (:mod:`precondrl.agents.rnd`) adds a prediction-error bonus on the normalised next
observation, divided by the running std of the discounted intrinsic return; the extrinsic and
intrinsic value heads are separate, intrinsic returns are non-episodic (episode ends do not cut
them), and advantages combine as ``ext_coef * A_E + int_coef * A_I``.

Placements plug in without changing the loop:
  * baseline / SV: the env's full action space; SV is applied at evaluation only;
  * SE: the env is an :class:`~precondrl.placements.Enforcer`, the policy simply sees Discrete(3);
  * SL: ``sl=SLSpec(...)`` adds P_psi (over phi, sigma at the observation's tail) and its
    cross-entropy loss ``sl_lambda * L_P`` to the same optimiser; the executed action is drawn
    from the joint distribution of :mod:`precondrl.placements.learner`;
  * masks: with ``masked=True`` the env's ``action_masks()`` masks the logits; masks are stored in
    the rollout and re-applied in the update so the PPO ratio is computed on the same support.

Throughput on 2 cores: ``async_rollout=True`` collects rollout k+1 in a worker process while the
learner updates on rollout k (:class:`~precondrl.agents.rollouts.AsyncRollouts`).

Resume: ``checkpoint.pt`` (written atomically) also holds the loop's own state, the update RNG,
the episode log and the envs mid-episode (async: the worker's envs and RNGs and the parameters its
rollout in flight acts with), so a run killed at any point and resumed with ``resume=True`` ends
with the uninterrupted run's weights and ``metrics.jsonl`` (rows logged after the checkpoint are
dropped and trained again; TensorBoard hides their events).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from precondrl.agents.action_sampling import check_mask_rows, coupled_sample, masked_logits
from precondrl.agents.base import AgentSpec, steps_from_rows
from precondrl.agents.ppo_config import PPORNDConfig
from precondrl.agents.ppo_nets import ActorCritic, SLSpec
from precondrl.agents.rnd import RunningMeanStd, discounted_forward, intrinsic_reward, rnd_net
from precondrl.agents.rollouts import AsyncRollouts, EpisodeLog, Rollout, SyncRollouts, gae
from precondrl.agents.runio import atomic_write, checkpoint_error, truncate_metrics, write_metrics_row
from precondrl.core.errors import CheckpointError
from precondrl.placements.learner import joint_logits, joint_to_env_action

__all__ = ["PPORND", "SPEC", "ActorCritic", "PPORNDConfig", "SLSpec", "build", "coupled_sample", "masked_logits"]


class PPORND:
    """Train and act. ``make_env`` builds one flat-observation env; ``n_envs`` of them are stepped here.

    Example:
        >>> from precondrl.domains.obstructed_maze import make_env  # doctest: +SKIP
        >>> agent = PPORND(lambda: make_env("se"), PPORNDConfig(total_steps=100_000))  # doctest: +SKIP
        >>> agent.learn(run_dir="runs/se-0")  # doctest: +SKIP
    """

    checkpoint = "checkpoint.pt"

    def __init__(self, make_env: Callable[[], gym.Env[Any, Any]], config: PPORNDConfig, sl: SLSpec | None = None):
        self.cfg = config
        self.make_env = make_env
        self.sl = sl
        probe = make_env()
        if not isinstance(probe.observation_space, gym.spaces.Box) or len(probe.observation_space.shape) != 1:
            raise ValueError(f"PPORND needs a flat Box observation, got {probe.observation_space}; use FlatObservation")
        if not isinstance(probe.action_space, gym.spaces.Discrete):
            raise ValueError(f"PPORND needs a Discrete action space, got {probe.action_space}")
        self.obs_dim = int(probe.observation_space.shape[0])
        self.n_actions = int(probe.action_space.n)
        if sl is not None and self.n_actions != sl.bn.n_actions:
            raise ValueError("SL trains on the full action space: wrap the env with an Observer, not an Enforcer")
        self.n_policy = len(sl.bn.navigation) if sl is not None else self.n_actions
        probe.close()
        torch.manual_seed(config.seed)
        self.net = ActorCritic(self.obs_dim, self.n_policy, config.hidden, sl, config.sl_shared)
        params = list(self.net.parameters())
        if config.rnd:
            self.rnd_target = rnd_net(self.obs_dim, config.rnd_hidden, config.rnd_out, deep=False).requires_grad_(False)
            self.rnd_pred = rnd_net(self.obs_dim, config.rnd_hidden, config.rnd_out, deep=True)
            params += list(self.rnd_pred.parameters())
        self.opt = torch.optim.Adam(params, lr=config.lr, eps=1e-5, fused=True)
        self.obs_rms = RunningMeanStd((self.obs_dim,))
        self.ret_rms = RunningMeanStd(())
        self.update_idx = 0
        self.global_step = 0
        self.act_rng = np.random.default_rng([config.seed, 2])  # act() without given uniforms
        self._rff: np.ndarray | None = None  # RND reward filter state (discounted intrinsic return per env)
        # the training loop's own state at the last checkpoint (update RNG, episode log, the envs
        # mid-episode): what makes a resumed run the uninterrupted one
        self._loop_state: dict[str, Any] | None = None
        self.session_steps = 0  # env steps the last learn() trained

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def act(self, obs: np.ndarray, masks: np.ndarray | None = None, deterministic: bool = False,
            u: np.ndarray | None = None, fallback: np.ndarray | None = None) -> np.ndarray:
        """Env actions for a batch of observations (SL: drawn from the joint nav + P_psi distribution).

        Args:
            obs: (N, obs_dim) observations.
            masks: optional (N, n_actions) legal sets; a sampled action outside one is redrawn among
                the legal actions (:func:`coupled_sample`), an argmax is taken over the legal ones.
            deterministic: take the argmax instead of sampling.
            u: (N, 2) uniforms in [0, 1) that decide the samples (each episode's own stream in
                :func:`~precondrl.experiments.runs.run_episodes`); if None, from ``self.act_rng``.
            fallback: optional (N, n_actions) set an action outside ``masks`` is replaced from (the
                policy's preference among them); default: ``masks`` itself.
        """
        logits, _, _, p_logits = self.net(torch.as_tensor(obs, dtype=torch.float32))
        if self.sl is not None:  # SL: one distribution over nav + P_psi outcomes, no mask at inference
            logits, masks = joint_logits(logits, p_logits), None  # type: ignore[arg-type]
        if deterministic:  # the argmax if it is in masks, else the best fallback action
            scores = logits.numpy()
            idx = scores.argmax(-1)
            if masks is not None:
                redraw = np.asarray(masks if fallback is None else fallback, dtype=bool)
                check_mask_rows(redraw)
                best = np.where(redraw, scores, -np.inf).argmax(-1)
                idx = np.where(np.asarray(masks, dtype=bool)[np.arange(len(idx)), idx], idx, best)
        else:
            draws = self.act_rng.random((len(logits), 2)) if u is None else u
            idx = coupled_sample(torch.softmax(logits, -1).numpy(), draws, masks, fallback)
        if self.sl is not None:
            return np.array([joint_to_env_action(self.sl.bn, int(i)) for i in idx])
        return idx

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Nets, optimiser, statistics, counters, torch's RNG and (inside :meth:`learn`) the loop's state."""
        s: dict[str, Any] = {
            "net": self.net.state_dict(), "opt": self.opt.state_dict(), "obs_rms": self.obs_rms.state(),
            "ret_rms": self.ret_rms.state(), "update_idx": self.update_idx, "global_step": self.global_step,
            "config": asdict(self.cfg), "torch_rng": torch.get_rng_state(), "rff": self._rff,
        }
        if self._loop_state is not None and self._loop_state["update_idx"] == self.update_idx:
            s["loop"] = self._loop_state
        if self.cfg.rnd:
            s["rnd_target"] = self.rnd_target.state_dict()
            s["rnd_pred"] = self.rnd_pred.state_dict()
        return s

    def load_state_dict(self, s: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (a checkpoint without the loop's state restarts the envs on a resume)."""
        self.net.load_state_dict(s["net"])
        self.opt.load_state_dict(s["opt"])
        self.obs_rms.load(s["obs_rms"])
        self.ret_rms.load(s["ret_rms"])
        self.update_idx, self.global_step = int(s["update_idx"]), int(s["global_step"])
        torch.set_rng_state(s["torch_rng"])
        self._rff = s.get("rff")
        self._loop_state = s.get("loop")  # None in checkpoints written before it was kept
        if self.cfg.rnd:
            self.rnd_target.load_state_dict(s["rnd_target"])
            self.rnd_pred.load_state_dict(s["rnd_pred"])

    def save(self, path: str | Path) -> None:
        """Write the checkpoint to ``path`` atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: torch.save(self.state_dict(), tmp))

    def load(self, path: str | Path) -> None:
        """Load a checkpoint written by :meth:`save`.

        Raises:
            CheckpointError: it does not exist or cannot be read (truncated, garbage, another config's shapes).
        """
        path = Path(path)
        if not path.exists():
            raise CheckpointError(f"checkpoint {str(path)!r} does not exist; train first or drop --resume")
        try:
            state = torch.load(path, weights_only=False)
            self.load_state_dict(state)
        except Exception as e:  # noqa: BLE001  (truncated zip, garbage bytes, another config's shapes)
            raise checkpoint_error(path, e) from e

    # ------------------------------------------------------------------ training
    def learn(self, run_dir: str | Path | None = None, *, resume: bool = False,
              callback: Callable[[dict[str, Any]], None] | None = None, progress: bool = False) -> list[dict[str, Any]]:
        """Train for ``total_steps``; returns per-update metric rows (short names; namespaced in ``metrics.jsonl``).

        Each update: collect a rollout, add RND's intrinsic rewards, compute both advantages, run the
        PPO epochs, log a row and, when due, checkpoint with the loop's own state.

        Args:
            run_dir: the run directory (``checkpoint.pt``, ``metrics.jsonl``, ``tb/``); None writes nothing.
            resume: continue from ``run_dir/checkpoint.pt``.
            callback: called with each update's row.
            progress: show a tqdm progress bar.

        Raises:
            CheckpointError: ``resume`` without a run directory, or with a checkpoint that cannot be read.
        """
        cfg = self.cfg
        self.session_steps = 0
        torch.set_num_threads(cfg.torch_threads)
        run = Path(run_dir) if run_dir is not None else None
        ckpt = run / "checkpoint.pt" if run else None
        loop = self._resume(run) if resume else None
        n, T = cfg.n_envs, cfg.n_steps
        batch = n * T
        n_updates = self._n_updates(run is not None)
        if self.update_idx >= n_updates:  # a finished run: nothing left to train
            return []

        def checkpoint_due(update_idx: int) -> bool:
            return ckpt is not None and (update_idx % cfg.checkpoint_every == 0 or update_idx == n_updates)

        kind = "async" if cfg.async_rollout else "sync"
        if resume and (loop is None or loop.get("kind") != kind):
            warnings.warn(f"checkpoint {str(ckpt)!r} does not hold the {kind} training loop's state (written by an "
                          "older version or another rollout mode): the resumed run restarts its envs on fresh seeds "
                          "and is not the uninterrupted run", stacklevel=2)
            loop = None
        # without a saved loop (a fresh run, an old checkpoint): seeds from the update index, as ever
        env_seed = cfg.seed * 10_000 + self.update_idx * n
        rng = np.random.default_rng(cfg.seed + self.update_idx)
        if loop is not None:
            rng.bit_generator.state = loop["np_rng"]
        source = self._rollouts(env_seed, rng, checkpoint_due, loop)  # first: the worker forks before any writer thread
        # a resume hides the TensorBoard events logged after its checkpoint (they are trained again)
        writer = _tb_writer(run, self.global_step + 1 if resume else None) if run else None
        metrics_fh = (run / "metrics.jsonl").open("a") if run else None
        episodes = EpisodeLog()
        if loop is not None:
            episodes.load(loop["episodes"])
        rows: list[dict[str, Any]] = []
        bar = _progress(n_updates * batch, self.global_step) if progress else None
        t0, step0 = time.perf_counter(), self.global_step

        try:
            while self.update_idx < n_updates:
                if cfg.anneal_lr:
                    self._anneal_lr(n_updates)
                # -------------------------------------------------------------- rollout
                t_roll = time.perf_counter()
                buf, finished = source.next(more=self.update_idx + 1 < n_updates)
                for r, counts in finished:
                    episodes.add(r, counts)
                self.global_step += batch
                # -------------------------------------------------------------- advantages
                int_r, rnd_in, rnd_tgt = self._intrinsic_rewards(buf)
                adv, ret_e, ret_i = self._advantages(buf, int_r)
                # -------------------------------------------------------------- update
                t_upd = time.perf_counter()
                stats = self._update(buf.obs.reshape(batch, -1), buf.act.reshape(-1), buf.logp.reshape(-1), adv.reshape(-1),
                                     ret_e.reshape(-1), ret_i.reshape(-1), buf.mask.reshape(batch, -1),
                                     buf.label.reshape(-1), rnd_in, rnd_tgt, rng)
                self.update_idx += 1
                # -------------------------------------------------------------- logging
                now = time.perf_counter()
                sps = (self.global_step - step0) / max(now - t0, 1e-9)
                row = {"update": self.update_idx, "global_step": self.global_step, "sps": round(sps, 1),
                       "rollout_s": round(t_upd - t_roll, 3), "update_s": round(now - t_upd, 3),
                       "intrinsic_reward": float(int_r.mean()), **episodes.summary(), **stats}
                rows.append(row)
                write_metrics_row(row, metrics_fh, writer)
                if bar is not None:
                    bar.update(batch)
                    bar.set_postfix(sps=f"{sps:.0f}", success=f"{row['success_recent']:.2f}")
                if callback:
                    callback(row)
                if ckpt and checkpoint_due(self.update_idx):
                    self._loop_state = {"update_idx": self.update_idx, "kind": kind, "np_rng": rng.bit_generator.state,
                                        "episodes": episodes.state(), "rollout": source.snapshot()}
                    self.save(ckpt)
        finally:
            source.close()
            for closing in (metrics_fh, writer, bar):
                if closing is not None:
                    closing.close()
        self.session_steps = steps_from_rows(rows)
        return rows

    def _resume(self, run: Path | None) -> dict[str, Any] | None:
        """Load the run's checkpoint and drop the metric rows after it; the loop state saved with it (or None)."""
        if run is None:
            raise CheckpointError("resume needs a run directory")
        self.load(run / "checkpoint.pt")
        truncate_metrics(run / "metrics.jsonl", self.global_step)
        return self._loop_state if self._loop_state and self._loop_state["update_idx"] == self.update_idx else None

    def _rollouts(self, env_seed: int, rng: np.random.Generator, checkpoint_due: Callable[[int], bool],
                  loop: dict[str, Any] | None) -> SyncRollouts | AsyncRollouts:
        """The rollout source: collected here, or by a worker process (``async_rollout``); resumed from ``loop``."""
        saved = loop["rollout"] if loop else None
        if self.cfg.async_rollout:
            return AsyncRollouts(self, env_seed, np.random.default_rng([self.cfg.seed, self.update_idx, 1]),
                                 checkpoint_due, saved)
        return SyncRollouts(self, env_seed, rng, saved)

    def _anneal_lr(self, n_updates: int) -> None:
        for g in self.opt.param_groups:
            g["lr"] = self.cfg.lr * (1.0 - self.update_idx / n_updates)

    def _n_updates(self, writes: bool) -> int:
        """Updates of the whole run (warns when ``checkpoint_every`` looks like env steps instead)."""
        cfg = self.cfg
        batch = cfg.n_envs * cfg.n_steps
        n_updates = max(1, cfg.total_steps // batch)
        if writes and cfg.checkpoint_every > n_updates and cfg.checkpoint_every >= batch:
            warnings.warn(f"checkpoint_every={cfg.checkpoint_every} counts PPO updates ({batch} env steps each), more "
                          f"than this run's {n_updates}: it checkpoints only at the end. For a checkpoint every K env "
                          f"steps set checkpoint_every=K // {batch}.", stacklevel=3)
        return n_updates

    def _intrinsic_rewards(self, buf: Rollout) -> tuple[np.ndarray, torch.Tensor | None, torch.Tensor | None]:
        """RND's normalised intrinsic rewards ``(T, n)``, with the predictor's inputs and targets (zeros without RND)."""
        cfg = self.cfg
        if not cfg.rnd:
            return np.zeros_like(buf.rew), None, None
        flat_next = buf.next_obs.reshape(cfg.n_envs * cfg.n_steps, -1)
        self.obs_rms.update(flat_next)
        int_r, rnd_in, rnd_tgt = intrinsic_reward(self.rnd_target, self.rnd_pred, self.obs_rms, flat_next)
        int_r = int_r.reshape(cfg.n_steps, cfg.n_envs)
        disc, self._rff = discounted_forward(int_r, cfg.int_gamma, self._rff)
        self.ret_rms.update(disc.reshape(-1))
        return int_r / np.sqrt(self.ret_rms.var + 1e-8), rnd_in, rnd_tgt

    def _advantages(self, buf: Rollout, int_r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The combined advantage ``ext_coef * A_E + int_coef * A_I`` and both returns (intrinsic: non-episodic)."""
        cfg = self.cfg
        adv_e = gae(buf.rew, buf.vext, buf.last_vext, buf.done, cfg.gamma, cfg.gae_lambda)
        adv_i = gae(int_r, buf.vint, buf.last_vint, np.zeros_like(buf.done), cfg.int_gamma, cfg.gae_lambda)
        adv = cfg.ext_coef * adv_e + (cfg.int_coef * adv_i if cfg.rnd else 0.0)
        return adv, adv_e + buf.vext, adv_i + buf.vint

    def _update(self, obs: np.ndarray, act: np.ndarray, logp: np.ndarray, adv: np.ndarray, ret_e: np.ndarray,
                ret_i: np.ndarray, masks: np.ndarray, labels: np.ndarray, rnd_in: torch.Tensor | None,
                rnd_tgt: torch.Tensor | None, rng: np.random.Generator) -> dict[str, float]:
        cfg = self.cfg
        batch = obs.shape[0]
        mb = batch // cfg.minibatches
        t = {k: torch.from_numpy(v) for k, v in dict(obs=obs, act=act, logp=logp, adv=adv, ret_e=ret_e,
                                                     ret_i=ret_i, masks=masks, labels=labels).items()}
        agg: dict[str, list[float]] = {k: [] for k in ("pg_loss", "v_loss", "entropy", "rnd_loss", "sl_loss", "clipfrac")}
        for _ in range(cfg.epochs):
            perm = torch.from_numpy(rng.permutation(batch))
            e = {k: v[perm] for k, v in t.items()}  # one gather per epoch; minibatches are slices of it
            for s in range(0, batch, mb):
                idx = perm[s:s + mb]
                m = {k: v[s:s + mb] for k, v in e.items()}
                logits, ve, vi, p_logits = self.net(m["obs"])
                if cfg.masked:
                    logits = masked_logits(logits, m["masks"])
                dist = torch.distributions.Categorical(logits=logits, validate_args=False)
                new_logp = dist.log_prob(m["act"])
                ratio = (new_logp - m["logp"]).exp()
                a = m["adv"]
                a = (a - a.mean()) / (a.std() + 1e-8)
                pg = torch.max(-a * ratio, -a * ratio.clamp(1 - cfg.clip, 1 + cfg.clip)).mean()
                v_loss = 0.5 * ((ve - m["ret_e"]) ** 2).mean()
                if cfg.rnd:
                    v_loss = v_loss + 0.5 * ((vi - m["ret_i"]) ** 2).mean()
                ent = dist.entropy().mean()
                loss = pg + cfg.vf_coef * v_loss - cfg.ent_coef * ent
                if rnd_in is not None and rnd_tgt is not None:  # predictor trains on a random share only
                    sub = idx[torch.rand(len(idx)) < cfg.update_proportion]
                    if len(sub):
                        rnd_loss = ((self.rnd_pred(rnd_in[sub]) - rnd_tgt[sub]) ** 2).mean()
                        loss = loss + rnd_loss
                        agg["rnd_loss"].append(float(rnd_loss.detach()))
                if self.sl is not None:
                    sl_loss = F.cross_entropy(p_logits, m["labels"])  # type: ignore[arg-type]
                    loss = loss + cfg.sl_lambda * sl_loss
                    agg["sl_loss"].append(float(sl_loss.detach()))
                self.opt.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_([p for g in self.opt.param_groups for p in g["params"]], cfg.max_grad_norm)
                self.opt.step()
                agg["pg_loss"].append(float(pg.detach()))
                agg["v_loss"].append(float(v_loss.detach()))
                agg["entropy"].append(float(ent.detach()))
                agg["clipfrac"].append(float(((ratio - 1).abs() > cfg.clip).float().mean()))
        return {k: float(np.mean(v)) for k, v in agg.items() if v}



def _tb_writer(run: Path, purge_step: int | None = None) -> Any:
    """TensorBoard's writer; ``purge_step``: hide events a killed session logged at or after that step."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional
        return None
    return SummaryWriter(str(run / "tb"), purge_step=purge_step)


def _progress(total: int, initial: int) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True)


def build(make_env: Callable[[], gym.Env[Any, Any]], config: Any, *, seed: int, steps: int,
          sl: SLSpec | None = None) -> PPORND:
    """PPO + RND on ``make_env`` with the run's config dict (``seed`` and ``steps`` are in it already)."""
    return PPORND(make_env, PPORNDConfig(**config), sl=sl)


SPEC = AgentSpec("ppo_rnd", PPORNDConfig, PPORND.checkpoint, build=build)
"""PPO + RND as the experiments see it (``--agent ppo_rnd``, MiniGrid's agent)."""
