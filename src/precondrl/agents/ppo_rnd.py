"""PPO + RND (Burda et al. 2019) in one loop you can read top to bottom (CleanRL style).

What RND needs and where it is below:
  * a fixed random target net and a trained predictor; intrinsic reward = prediction error;
  * observation normalisation (running mean/std, clipped to [-5, 5]) for the RND input;
  * intrinsic rewards divided by the running std of the *discounted intrinsic return*;
  * separate extrinsic and intrinsic value heads; intrinsic returns are non-episodic
    (episode ends do not cut them); advantages combine as ``ext_coef * A_E + int_coef * A_I``.

Placements plug in without changing the loop:
  * baseline / SV: the env's full action space; SV is applied at evaluation only;
  * SE: the env is an :class:`~precondrl.placements.Enforcer`, the policy simply sees Discrete(3);
  * SL: ``sl=SLSpec(...)`` adds P_psi (over phi, sigma at the observation's tail) and its
    cross-entropy loss ``sl_lambda * L_P`` to the same optimiser; the executed action is drawn
    from the joint distribution of :mod:`precondrl.placements.learner`;
  * masks: with ``masked=True`` the env's ``action_masks()`` masks the logits; masks are stored in
    the rollout and re-applied in the update so the PPO ratio is computed on the same support.

Throughput on 2 cores: ``async_rollout=True`` collects rollout k+1 in a worker process while the
learner updates on rollout k (see :class:`_AsyncRollouts`).

Resume: ``checkpoint.pt`` (written atomically) also holds the loop's own state, the update RNG,
the episode log and the envs mid-episode (async: the worker's envs and RNGs and the parameters its
rollout in flight acts with), so a run killed at any point and resumed with ``resume=True`` ends
with the uninterrupted run's weights and ``metrics.jsonl`` (rows logged after the checkpoint are
dropped and trained again; TensorBoard hides their events).
"""

from __future__ import annotations

import json
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from precondrl.agents.runio import atomic_write, checkpoint_error, dump_state, load_state, truncate_metrics
from precondrl.core.bn import PreconditionBN
from precondrl.core.errors import CheckpointError, EmptyMaskError
from precondrl.core.trace import EVENT_KINDS
from precondrl.placements.learner import SLLabeler, joint_logits, joint_to_env_action, make_p_head

__all__ = ["PPORND", "ActorCritic", "PPORNDConfig", "SLSpec", "masked_logits"]


@dataclass
class PPORNDConfig:
    """Hyper-parameters of :class:`PPORND` (defaults: the ones used for every ObstructedMaze row).

    An update consumes one rollout of ``n_envs * n_steps`` env steps; a run makes
    ``max(1, total_steps // (n_envs * n_steps))`` updates.
    """

    total_steps: int = 10_000_000
    """Training length in env steps summed over all envs (>= 1; rounded down to whole updates, at least one)."""
    n_envs: int = 16
    """Envs stepped in this process, or in the rollout worker with ``async_rollout`` (>= 1; subprocess envs
    do not pay on 2 cores)."""
    n_steps: int = 128
    """Rollout length per env and update (>= 1)."""
    epochs: int = 8
    """Passes over each rollout per update (>= 1)."""
    minibatches: int = 8
    """Minibatches per epoch (>= 1): each has ``n_envs * n_steps // minibatches`` samples."""
    lr: float = 2.5e-4
    """Adam learning rate (eps 1e-5) of the actor-critic, P_psi and the RND predictor (> 0)."""
    anneal_lr: bool = True
    """Decay the learning rate linearly from ``lr`` towards 0 over the run's updates."""
    gamma: float = 0.99
    """Extrinsic discount, in [0, 1] (MiniGrid's reward already decays with episode length)."""
    int_gamma: float = 0.99
    """Intrinsic discount, in [0, 1]; intrinsic returns are non-episodic (episode ends do not cut them)."""
    gae_lambda: float = 0.95
    """GAE's lambda for both advantages, in [0, 1]."""
    clip: float = 0.2
    """PPO's clip range of the probability ratio (> 0): the ratio is clipped to ``[1 - clip, 1 + clip]``."""
    ent_coef: float = 0.01
    """Weight of the policy entropy bonus in the loss (>= 0)."""
    vf_coef: float = 0.5
    """Weight of the value loss, ``0.5 * MSE`` of the extrinsic head plus, with ``rnd``, the intrinsic one (>= 0)."""
    max_grad_norm: float = 0.5
    """Maximum global gradient norm of an optimiser step (> 0)."""
    ext_coef: float = 2.0
    """Weight of the extrinsic advantage in ``ext_coef * A_E + int_coef * A_I`` (>= 0)."""
    int_coef: float = 1.0
    """Weight of the intrinsic (RND) advantage (>= 0); ignored with ``rnd=False``."""
    rnd: bool = True
    """Random network distillation: a fixed random target net, a trained predictor and their prediction
    error (on normalised observations) as intrinsic reward; False trains on the extrinsic reward alone."""
    rnd_out: int = 64
    """Output (feature) dimension of the RND target and predictor (>= 1)."""
    rnd_hidden: int = 128
    """Hidden width of the RND nets (>= 1; the predictor has one hidden layer more than the target)."""
    update_proportion: float = 0.25
    """Share in [0, 1] of each minibatch the RND predictor trains on (a random subset)."""
    hidden: int = 128
    """Width of the actor-critic's two-layer MLP trunk (>= 1)."""
    masked: bool = False
    """Mask the policy's logits with the env's ``action_masks()``; the masks are stored in the rollout and
    re-applied in the update, so the PPO ratio is taken on the same support."""
    sl_lambda: float = 1.0
    """SL only: weight of P_psi's cross-entropy loss ``sl_lambda * L_P`` in the shared loss (>= 0)."""
    sl_shared: bool = False
    """SL only: P_psi also reads the shared trunk (``L = L_pi + lambda L_P`` through the trunk), not only (phi, sigma)."""
    torch_threads: int = 1
    """torch's thread count in the learner (>= 1)."""
    async_rollout: bool = False
    """Collect the next rollout in a worker process while this one updates (uses a second core): the
    rollout is then one update stale, which PPO's ratio against the stored behaviour log-probs
    absorbs; same seed, same trajectory."""
    checkpoint_every: int = 25
    """Updates between checkpoints (an int >= 1; an update is ``n_envs * n_steps`` env steps; SAC and the GNN
    count env steps instead); the last update always writes one."""
    seed: int = 0
    """Seeds torch (weights), the envs (``seed * 10000`` on) and the minibatch and action draws."""

    def __post_init__(self) -> None:
        """Check the config.

        Raises:
            ValueError: ``checkpoint_every`` is not an int >= 1.
        """
        if not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every counts PPO updates between checkpoints and must be an int >= 1, "
                             f"got {self.checkpoint_every!r}")


@dataclass
class SLSpec:
    """Where SL finds phi, sigma: the last ``tail`` entries of the flat observation start with them."""

    bn: PreconditionBN
    tail: int
    labeler: SLLabeler = field(init=False)

    def __post_init__(self) -> None:
        self.labeler = SLLabeler(self.bn)

    @property
    def n_features(self) -> int:
        return self.bn.feature_dim


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Set illegal logits to a large negative number; an all-false row raises :class:`EmptyMaskError`."""
    _check_rows(mask.numpy())
    return torch.where(mask, logits, torch.full_like(logits, -1e8))


def coupled_sample(probs: np.ndarray, u: np.ndarray, legal: np.ndarray | None = None,
                   fallback: np.ndarray | None = None) -> np.ndarray:
    """Draw one action per row of ``probs`` (N, A) from the uniforms ``u`` (N, 2), within ``legal``.

    The unrestricted inverse-CDF draw from ``u[:, 0]`` is kept wherever it is legal; only where it is
    not is the action drawn again, from ``u[:, 1]``, among the ``fallback`` actions (default: the
    legal ones). With the default that is exactly a draw from the masked (renormalised)
    distribution, and in every case it is the unmasked policy's own draw wherever the mask does not
    bind, so a masked and an unmasked run on the same uniforms part only at the steps the mask
    changed: SV against its baseline becomes a paired comparison.

    Example:
        >>> coupled_sample(np.array([[0.5, 0.5]]), np.array([[0.9, 0.2]]), np.array([[True, False]]))
        array([0])
    """
    first = _inverse_cdf(probs, u[:, 0])
    if legal is None:
        return first
    legal = np.asarray(legal, dtype=bool)
    redraw = legal if fallback is None else np.asarray(fallback, dtype=bool)
    _check_rows(redraw)
    kept = legal[np.arange(len(first)), first]
    return np.where(kept, first, _inverse_cdf(np.where(redraw, probs, 0.0), u[:, 1], redraw))


def _check_rows(mask: np.ndarray) -> None:
    empty = ~mask.any(axis=-1)
    if empty.any():
        raise EmptyMaskError(f"action mask row {int(np.flatnonzero(empty)[0])} allows no action; "
                             "a BN mask always allows navigation")


def _inverse_cdf(weights: np.ndarray, u: np.ndarray, support: np.ndarray | None = None) -> np.ndarray:
    c = np.cumsum(weights, axis=-1)
    idx = (c > u[:, None] * c[:, -1:]).argmax(-1)
    if support is not None:  # rows whose legal actions all have probability 0 (underflow): uniform over them
        dead = c[:, -1] <= 0
        if dead.any():
            idx[dead] = _inverse_cdf(support[dead].astype(float), u[dead])
    return idx


def _layer(i: int, o: int, std: float = float(np.sqrt(2))) -> nn.Linear:
    lin = nn.Linear(i, o)
    nn.init.orthogonal_(lin.weight, std)
    nn.init.zeros_(lin.bias)
    return lin


class ActorCritic(nn.Module):
    """Shared MLP trunk, a policy head and extrinsic + intrinsic value heads (+ optional P_psi)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int, sl: SLSpec | None = None, sl_shared: bool = False):
        super().__init__()
        self.trunk = nn.Sequential(_layer(obs_dim, hidden), nn.ReLU(), _layer(hidden, hidden), nn.ReLU())
        self.pi = _layer(hidden, n_actions, 0.01)
        self.v_ext = _layer(hidden, 1, 1.0)
        self.v_int = _layer(hidden, 1, 1.0)
        self.sl = sl
        self.sl_shared = sl_shared
        if sl is not None:
            self.p_head = make_p_head(sl.n_features + (hidden if sl_shared else 0), len(sl.bn.structural))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        h = self.trunk(obs)
        p_logits = None
        if self.sl is not None:
            start = obs.shape[-1] - self.sl.tail
            feats = obs[..., start : start + self.sl.n_features]
            p_logits = self.p_head(torch.cat([feats, h], -1) if self.sl_shared else feats)
        return self.pi(h), self.v_ext(h).squeeze(-1), self.v_int(h).squeeze(-1), p_logits


class RunningMeanStd:
    """Parallel-variance running statistics (numpy)."""

    def __init__(self, shape: tuple[int, ...] = ()) -> None:
        self.mean = np.zeros(shape, np.float64)
        self.var = np.ones(shape, np.float64)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        bm, bv, bc = x.mean(0), x.var(0), x.shape[0]
        delta, tot = bm - self.mean, self.count + bc
        self.mean = self.mean + delta * bc / tot
        self.var = (self.var * self.count + bv * bc + delta**2 * self.count * bc / tot) / tot
        self.count = tot

    def state(self) -> dict[str, Any]:
        return {"mean": self.mean, "var": self.var, "count": self.count}

    def load(self, s: dict[str, Any]) -> None:
        self.mean, self.var, self.count = np.asarray(s["mean"]), np.asarray(s["var"]), float(s["count"])


def _rnd_net(obs_dim: int, hidden: int, out: int, deep: bool) -> nn.Sequential:
    layers: list[nn.Module] = [_layer(obs_dim, hidden), nn.LeakyReLU()]
    if deep:  # the predictor is one layer deeper than the fixed target, as in Burda et al.
        layers += [_layer(hidden, hidden), nn.LeakyReLU()]
    layers.append(_layer(hidden, out, 1.0))
    return nn.Sequential(*layers)


class PPORND:
    """Train and act. ``make_env`` builds one flat-observation env; ``n_envs`` of them are stepped here.

    Example:
        >>> from precondrl.domains.obstructed_maze import make_env  # doctest: +SKIP
        >>> agent = PPORND(lambda: make_env("se"), PPORNDConfig(total_steps=100_000))  # doctest: +SKIP
        >>> agent.learn(run_dir="runs/se-0")  # doctest: +SKIP
    """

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
            self.rnd_target = _rnd_net(self.obs_dim, config.rnd_hidden, config.rnd_out, deep=False).requires_grad_(False)
            self.rnd_pred = _rnd_net(self.obs_dim, config.rnd_hidden, config.rnd_out, deep=True)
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
                _check_rows(redraw)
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
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: torch.save(self.state_dict(), tmp))

    def load(self, path: str | Path) -> None:
        path = Path(path)
        if not path.exists():
            raise CheckpointError(f"checkpoint {str(path)!r} does not exist; train first or drop --resume")
        try:
            state = torch.load(path, weights_only=False)
            self.load_state_dict(state)
        except Exception as e:  # noqa: BLE001  (truncated zip, garbage bytes, another config's shapes)
            raise checkpoint_error(path, e) from e

    # ------------------------------------------------------------------ training
    def _intrinsic(self, next_obs: np.ndarray) -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
        """Intrinsic rewards, plus the normalised RND input and the (fixed) target features for the update."""
        x = torch.as_tensor(((next_obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + 1e-8)).clip(-5, 5),
                            dtype=torch.float32)
        with torch.no_grad():
            target = self.rnd_target(x)
            r = ((target - self.rnd_pred(x)) ** 2).sum(-1).div(2).numpy()
        return r, x, target

    def learn(self, run_dir: str | Path | None = None, *, resume: bool = False,
              callback: Callable[[dict[str, Any]], None] | None = None, progress: bool = False) -> list[dict[str, Any]]:
        """Train for ``total_steps``; returns per-update metric rows (also written to ``metrics.jsonl``)."""
        cfg = self.cfg
        torch.set_num_threads(cfg.torch_threads)
        run = Path(run_dir) if run_dir is not None else None
        ckpt = run / "checkpoint.pt" if run else None
        loop: dict[str, Any] | None = None
        if resume:
            if ckpt is None:
                raise CheckpointError("resume needs a run directory")
            self.load(ckpt)
            truncate_metrics(run / "metrics.jsonl", self.global_step)  # type: ignore[operator]
            loop = self._loop_state if self._loop_state and self._loop_state["update_idx"] == self.update_idx else None
        n, T = cfg.n_envs, cfg.n_steps
        batch = n * T
        n_updates = max(1, cfg.total_steps // batch)
        if run is not None and cfg.checkpoint_every > n_updates and cfg.checkpoint_every >= batch:
            warnings.warn(f"checkpoint_every={cfg.checkpoint_every} counts PPO updates ({batch} env steps each), more "
                          f"than this run's {n_updates}: it checkpoints only at the end. For a checkpoint every K env "
                          f"steps set checkpoint_every=K // {batch}.", stacklevel=2)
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
        source: _SyncRollouts | _AsyncRollouts  # started first: the worker forks before any writer thread
        if cfg.async_rollout:
            source = _AsyncRollouts(self, env_seed, np.random.default_rng([cfg.seed, self.update_idx, 1]),
                                    checkpoint_due, loop["rollout"] if loop else None)
        else:
            source = _SyncRollouts(self, env_seed, rng, loop["rollout"] if loop else None)
        # a resume hides the TensorBoard events logged after its checkpoint (they are trained again)
        writer = _tb_writer(run, self.global_step + 1 if resume else None) if run else None
        metrics_fh = (run / "metrics.jsonl").open("a") if run else None
        episodes = _EpisodeLog()
        if loop is not None:
            episodes.load(loop["episodes"])
        rows: list[dict[str, Any]] = []
        bar = _progress(n_updates * batch, self.global_step) if progress else None
        t0, step0 = time.perf_counter(), self.global_step

        try:
            while self.update_idx < n_updates:
                if cfg.anneal_lr:
                    for g in self.opt.param_groups:
                        g["lr"] = cfg.lr * (1.0 - self.update_idx / n_updates)
                # ---------------------------------------------------------- rollout
                t_roll = time.perf_counter()
                buf, finished = source.next(more=self.update_idx + 1 < n_updates)
                for r, counts in finished:
                    episodes.add(r, counts)
                self.global_step += batch
                # -------------------------------------------------------------- advantages
                flat_next = buf.next_obs.reshape(batch, -1)
                if cfg.rnd:
                    self.obs_rms.update(flat_next)
                    int_r, rnd_in, rnd_tgt = self._intrinsic(flat_next)
                    int_r = int_r.reshape(T, n)
                    disc, self._rff = _discounted_forward(int_r, cfg.int_gamma, self._rff)
                    self.ret_rms.update(disc.reshape(-1))
                    int_r = int_r / np.sqrt(self.ret_rms.var + 1e-8)
                else:
                    int_r, rnd_in, rnd_tgt = np.zeros_like(buf.rew), None, None
                adv_e = _gae(buf.rew, buf.vext, buf.last_vext, buf.done, cfg.gamma, cfg.gae_lambda)
                adv_i = _gae(int_r, buf.vint, buf.last_vint, np.zeros_like(buf.done), cfg.int_gamma, cfg.gae_lambda)
                ret_e, ret_i = adv_e + buf.vext, adv_i + buf.vint
                adv = cfg.ext_coef * adv_e + (cfg.int_coef * adv_i if cfg.rnd else 0.0)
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
                if metrics_fh:
                    metrics_fh.write(json.dumps(row) + "\n")
                    metrics_fh.flush()
                if writer:
                    for k, v in row.items():
                        if isinstance(v, int | float) and v == v:
                            writer.add_scalar(k, v, self.global_step)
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
            if metrics_fh:
                metrics_fh.close()
            if writer:
                writer.close()
            if bar is not None:
                bar.close()
        return rows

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



# ---------------------------------------------------------------------- rollouts
@dataclass
class _Rollout:
    """One rollout's arrays, time-major ``(T, n, ...)``; ``last_v*``: the behaviour net's values after it."""

    obs: np.ndarray
    next_obs: np.ndarray
    act: np.ndarray
    logp: np.ndarray
    rew: np.ndarray
    done: np.ndarray
    vext: np.ndarray
    vint: np.ndarray
    mask: np.ndarray
    label: np.ndarray
    last_vext: np.ndarray
    last_vint: np.ndarray

    @classmethod
    def zeros(cls, T: int, n: int, obs_dim: int, n_policy: int, shared: bool = False) -> _Rollout:
        def z(shape: tuple[int, ...], dtype: torch.dtype) -> np.ndarray:
            t = torch.zeros(shape, dtype=dtype)
            return (t.share_memory_() if shared else t).numpy()  # shared: a worker process writes it in place

        f, i = torch.float32, torch.int64
        out = cls(z((T, n, obs_dim), f), z((T, n, obs_dim), f), z((T, n), i), z((T, n), f), z((T, n), f),
                  z((T, n), f), z((T, n), f), z((T, n), f), z((T, n, n_policy), torch.bool), z((T, n), i),
                  z((n,), f), z((n,), f))
        out.mask[:] = True
        return out


class _Collector:
    """Steps ``n_envs`` envs for one rollout with ``net`` (the behaviour policy) into a :class:`_Rollout`."""

    def __init__(self, agent: PPORND, net: ActorCritic, env_seed: int, rng: np.random.Generator,
                 saved: bytes | None = None) -> None:
        self.cfg, self.sl, self.net, self.rng = agent.cfg, agent.sl, net, rng
        restored = load_state(saved, "the training envs")
        if restored is not None and len(restored["envs"]) == agent.cfg.n_envs:  # the envs as they were, mid-episode
            self.envs: list[gym.Env[Any, Any]] = restored["envs"]
            self.obs: np.ndarray = restored["obs"]
        else:
            self.envs = [agent.make_env() for _ in range(agent.cfg.n_envs)]
            self.obs = np.stack([e.reset(seed=env_seed + i)[0] for i, e in enumerate(self.envs)]).astype(np.float32)
        if self.sl is not None:
            self.struct_ids = np.array([sa.action for sa in self.sl.bn.structural])
            self.nav_ids = np.asarray(self.sl.bn.navigation)

    @torch.no_grad()
    def collect(self, buf: _Rollout) -> list[tuple[float, dict[str, int]]]:
        """Fill ``buf``; returns (final reward, trace counts) of each episode that ended in it."""
        cfg, envs, obs, n = self.cfg, self.envs, self.obs, self.cfg.n_envs
        finished: list[tuple[float, dict[str, int]]] = []
        for t in range(cfg.n_steps):
            buf.obs[t] = obs
            if cfg.masked:
                buf.mask[t] = np.stack([e.get_wrapper_attr("action_masks")() for e in envs])
            if self.sl is not None:
                buf.label[t] = [self.sl.labeler(e.get_wrapper_attr("evaluation")) for e in envs]
            logits, ve, vi, p_logits = self.net(torch.from_numpy(obs))
            if cfg.masked:
                logits = masked_logits(logits, torch.from_numpy(buf.mask[t]))
            dist = torch.distributions.Categorical(logits=logits, validate_args=False)
            a = dist.sample()
            buf.logp[t] = dist.log_prob(a).numpy()
            buf.act[t], buf.vext[t], buf.vint[t] = a.numpy(), ve.numpy(), vi.numpy()
            executed = buf.act[t]
            if self.sl is not None:  # P_psi picks a structural action or "none" (then the nav action runs)
                p = torch.softmax(p_logits, -1).numpy()  # type: ignore[union-attr]
                s = (p.cumsum(-1) > self.rng.random((n, 1))).argmax(-1)
                executed = np.where(s > 0, self.struct_ids[np.maximum(s - 1, 0)], self.nav_ids[buf.act[t]])
            for i, e in enumerate(envs):
                o, r, term, trunc, info = e.step(int(executed[i]))
                buf.rew[t, i] = r
                buf.next_obs[t, i] = o
                buf.done[t, i] = float(term or trunc)
                if term or trunc:
                    finished.append((float(r), dict(info.get("precond", {}).get("episode", {}))))
                    o, _ = e.reset()
                obs[i] = o
        _, ve_last, vi_last, _ = self.net(torch.from_numpy(obs))
        buf.last_vext[:], buf.last_vint[:] = ve_last.numpy(), vi_last.numpy()
        return finished

    def dump(self) -> bytes | None:
        """The envs mid-episode and their current observations, for a checkpoint."""
        return dump_state({"envs": self.envs, "obs": self.obs}, "the training envs")

    def close(self) -> None:
        for e in self.envs:
            e.close()


class _SyncRollouts:
    """The plain PPO schedule: each rollout is collected with the current net, then the update runs."""

    def __init__(self, agent: PPORND, env_seed: int, rng: np.random.Generator,
                 state: dict[str, Any] | None = None) -> None:
        self.collector = _Collector(agent, agent.net, env_seed, rng, state["envs"] if state else None)
        cfg = agent.cfg
        self.buf = _Rollout.zeros(cfg.n_steps, cfg.n_envs, agent.obs_dim, agent.n_policy)

    def next(self, more: bool) -> tuple[_Rollout, list[tuple[float, dict[str, int]]]]:
        return self.buf, self.collector.collect(self.buf)

    def snapshot(self) -> dict[str, Any]:
        """What a resume needs to go on with the next rollout (the update RNG is saved beside)."""
        return {"envs": self.collector.dump()}

    def close(self) -> None:
        self.collector.close()


class _AsyncRollouts:
    """Rollout k+1 is collected in a worker process (own envs, a shared-memory copy of the net) while
    the learner updates on rollout k: two rollout buffers alternate, the worker acts with the
    parameters published before its rollout started (one update behind the learner).

    A checkpoint taken after update k must let a resume go on with rollout k+1, which the worker is
    already collecting: so the worker sends its state (envs, RNGs) at the end of each rollout whose
    update ``checkpoint_due``, and :meth:`snapshot` adds the parameters rollout k+1 runs with.
    """

    def __init__(self, agent: PPORND, env_seed: int, rng: np.random.Generator,
                 checkpoint_due: Callable[[int], bool] = lambda u: False, state: dict[str, Any] | None = None) -> None:
        import copy
        import multiprocessing as mp

        self.agent = agent
        cfg = agent.cfg
        self.shared_net = copy.deepcopy(agent.net)
        if state is not None and state.get("behaviour_net") is not None:  # a resume: the net rollout k+1 runs with
            self.shared_net.load_state_dict(state["behaviour_net"])
        self.shared_net.share_memory()
        self.bufs = [_Rollout.zeros(cfg.n_steps, cfg.n_envs, agent.obs_dim, agent.n_policy, shared=True)
                     for _ in range(2)]
        self.due = checkpoint_due
        self.worker_state: dict[str, Any] | None = None  # the worker's, at the end of the last rollout received
        ctx = mp.get_context("fork")  # the env factory is a closure: inherit it, never pickle it
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_rollout_worker, daemon=True,
                                args=(agent, self.shared_net, self.bufs, env_seed, rng, child,
                                      state.get("worker") if state else None))
        self.proc.start()
        child.close()
        self.rollout = agent.update_idx  # index of the rollout the worker collects
        self.conn.send(("collect", 0, self.due(self.rollout + 1)))

    def _publish(self) -> None:
        with torch.no_grad():
            for dst, src in zip(self.shared_net.parameters(), self.agent.net.parameters(), strict=True):
                dst.copy_(src)

    def next(self, more: bool) -> tuple[_Rollout, list[tuple[float, dict[str, int]]]]:
        msg = self.conn.recv()
        if msg[0] == "error":
            raise RuntimeError(f"the rollout worker failed:\n{msg[1]}")
        slot, finished, self.worker_state = msg[1], msg[2], msg[3]
        if more:  # start the next rollout before this one's update: that is the overlap
            self._publish()
            self.rollout += 1
            self.conn.send(("collect", 1 - slot, self.due(self.rollout + 1)))
        return self.bufs[slot], finished

    def snapshot(self) -> dict[str, Any]:
        """The worker's state after the rollout just received and the parameters of the one it collects now."""
        net = {k: v.detach().clone() for k, v in self.shared_net.state_dict().items()}
        return {"worker": self.worker_state, "behaviour_net": net}

    def close(self) -> None:
        if self.proc.is_alive():
            try:
                self.conn.send(("close", None, False))
            except OSError:  # the worker is already gone
                pass
            self.proc.join(timeout=10)
            if self.proc.is_alive():
                self.proc.terminate()
        self.conn.close()


def _rollout_worker(agent: PPORND, net: ActorCritic, bufs: list[_Rollout], env_seed: int,
                    rng: np.random.Generator, conn: Any, state: dict[str, Any] | None = None) -> None:
    import traceback

    torch.set_num_threads(1)
    collector = None
    try:
        saved = None
        if state is not None:  # a resume: the worker's RNGs and envs as they were after its last rollout
            rng.bit_generator.state = state["rng"]
            torch.set_rng_state(torch.from_numpy(np.array(state["torch_rng"], dtype=np.uint8)))
            saved = state["envs"]
        collector = _Collector(agent, net, env_seed, rng, saved)
        while True:
            cmd, slot, snapshot = conn.recv()
            if cmd == "close":
                break
            finished = collector.collect(bufs[slot])
            mine = None
            if snapshot:  # the learner checkpoints after this rollout's update
                mine = {"envs": collector.dump(), "rng": rng.bit_generator.state,
                        "torch_rng": torch.get_rng_state().numpy().copy()}
            conn.send(("done", slot, finished, mine))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):  # the learner is gone (killed, or closed its end)
        pass
    except Exception:  # noqa: BLE001  (report to the learner, which raises)
        try:
            conn.send(("error", traceback.format_exc()))
        except OSError:
            pass
    finally:
        if collector is not None:
            collector.close()


def _gae(rew: np.ndarray, val: np.ndarray, last_val: np.ndarray, done: np.ndarray, gamma: float, lam: float) -> np.ndarray:
    """GAE where ``done[t]`` marks that the episode ended after step t (the env was reset)."""
    T = rew.shape[0]
    adv = np.zeros_like(rew)
    last = np.zeros_like(last_val)
    for t in reversed(range(T)):
        nv = last_val if t == T - 1 else val[t + 1]
        nonterm = 1.0 - done[t]
        delta = rew[t] + gamma * nv * nonterm - val[t]
        last = delta + gamma * lam * nonterm * last
        adv[t] = last
    return adv


def _discounted_forward(int_r: np.ndarray, gamma: float, state: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """RND's reward filter: running discounted intrinsic return per env, carried across updates."""
    if state is None or state.shape != int_r.shape[1:]:
        state = np.zeros(int_r.shape[1:])
    out = np.zeros_like(int_r)
    for t in range(int_r.shape[0]):
        state = state * gamma + int_r[t]
        out[t] = state
    return out, state


class _EpisodeLog:
    """Counts finished episodes from the (immediately reset) envs; success = positive final reward."""

    def __init__(self) -> None:
        self.n = 0
        self.recent: deque[tuple[float, float, dict[str, int]]] = deque(maxlen=100)

    def state(self) -> dict[str, Any]:
        return {"n": self.n, "recent": list(self.recent)}

    def load(self, state: dict[str, Any]) -> None:
        self.n = int(state["n"])
        self.recent.clear()
        self.recent.extend(tuple(r) for r in state["recent"])  # type: ignore[misc]

    def add(self, final_reward: float, counts: dict[str, int]) -> None:
        self.n += 1
        self.recent.append((float(final_reward > 0), float(final_reward), counts))

    def summary(self) -> dict[str, Any]:
        if not self.recent:
            return {"episodes": self.n, "success_recent": float("nan"), "return_recent": float("nan")}
        out: dict[str, Any] = {
            "episodes": self.n,
            "success_recent": float(np.mean([s for s, _, _ in self.recent])),
            "return_recent": float(np.mean([r for _, r, _ in self.recent])),
        }
        for k in EVENT_KINDS:
            out[f"per_episode_{k}"] = float(np.mean([c.get(k, 0) for _, _, c in self.recent]))
        return out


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
