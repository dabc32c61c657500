"""Train a goal-conditioned GNN + HER navigation policy for the taxi (paper section "beyond embodied").

:class:`GNNHERTrainer` is DQN with double-Q targets on (node, slot, next node, goal) transitions,
reward ``-edge_length / cost_unit``, termination on reaching the goal, a hard-synced target network,
epsilon-greedy exploration and a Huber loss. ``n_envs`` envs step in lockstep; each acts greedily
from its goal's cached Q table (:class:`~precondrl.domains.astoria.gnn_policy.QTablePolicy`, one
no-grad forward per goal), and the cache is refreshed every ``table_refresh`` env steps (a lagged
actor). A training round runs every ``train_every`` env steps: ``updates_per_train`` TD steps, each
on ``goals_per_batch`` goals of the :class:`~precondrl.agents.goal_replay.HERReplay` (one online and
one target forward per goal). With ``return_bound`` the TD target of a stretch that really reached
its goal is never below that stretch's return (moves are deterministic, so the return bounds ``Q*``
from below). With ``arch="vin"``, ``cost_loss`` > 0 adds a reward-model loss (the learned move
costs regressed on the sampled moves' observed costs).

The value net (``arch``): :class:`~precondrl.agents.goal_gnn.GoalGNN`,
:class:`~precondrl.agents.goal_vin.GoalVIN` or :class:`~precondrl.agents.metric_gnn.GoalMetricGNN`
(the paper rows'; with ``refine`` > 0 its goal-refined variant).

Placements (the policy only navigates):

* ``se``: full two-leg trips through :class:`~precondrl.placements.Enforcer`; g* (BN) picks the
  leg's goal, pickup/dropoff fire by the gate during training and evaluation.
* ``sv``: BN-unaware training on single navigation legs (source -> passenger of a training trip)
  on the raw env; the Verifier gate is added only at inference.
* ``sl``: trips through an :class:`~precondrl.placements.Observer`; a head P_psi over
  (phi, sigma) is trained by cross-entropy on the BN's labels (:class:`~precondrl.placements.learner.SLLabeler`)
  and combined with the navigation Q (as logits ``Q / sl_temperature``) by one joint argmax, no mask.

Runs are resumable: ``config.json``, ``metrics.jsonl`` and an atomically written ``checkpoint.pt``
(networks, optimisers, replay, RNG states, counters and, taken during :meth:`GNNHERTrainer.train`,
the loop's own state: the envs mid-episode, their unfinished episodes, the cached Q tables, the
schedule) in the run directory; a run killed and resumed from its last checkpoint trains exactly
as the uninterrupted run (its ``metrics.jsonl`` rows after that checkpoint are dropped and redone).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from precondrl.agents.goal_gnn import GoalGNN, GoalValueNet
from precondrl.agents.goal_replay import GoalBatch, HERReplay
from precondrl.agents.goal_vin import GoalVIN, vin_values
from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors
from precondrl.agents.metric_gnn import GoalMetricGNN, GoalRefinedMetricGNN
from precondrl.agents.runio import atomic_write, checkpoint_error, dump_state, load_state, truncate_metrics, write_metrics_row
from precondrl.domains.astoria import load_network, make_bn, make_env, split_nodes, target_node, train_trip_sampler
from precondrl.domains.astoria.gnn_config import GNNHERConfig
from precondrl.domains.astoria.gnn_policy import QTablePolicy
from precondrl.placements.learner import SLLabeler, joint_logits, joint_to_env_action, make_p_head

__all__ = ["CHECKPOINT", "CONFIG", "METRICS", "GNNHERTrainer"]

CHECKPOINT = "checkpoint.pt"
CONFIG = "config.json"
METRICS = "metrics.jsonl"

_ENV_KIND = {"se": "se", "sv": "raw", "sl": "sl"}  # SV trains BN-unaware on the raw env


def _raw_obs(ob: Any) -> Any:
    """The taxi's own observation inside a wrapper's ``{"obs", "precond"}`` dict."""
    return ob["obs"] if isinstance(ob, dict) else ob


@dataclass
class _Loop:
    """:meth:`GNNHERTrainer.train`'s state between lockstep rounds (what a checkpoint inside it keeps).

    ``stage[i]`` holds env ``i``'s unfinished episode as four lists: node, slot, next node, goal.
    ``next_*`` are the env-step counts at which the next refresh, training round, log row and
    checkpoint are due; ``losses`` are the TD losses since the last log row.
    """

    envs: list[Any]
    obs: list[Any]
    stage: list[list[list[int]]]
    next_train: int
    next_refresh: int
    next_log: int
    next_ck: int
    losses: list[float]

    def to_checkpoint(self, env_steps: int, checkpoint_every: int, tables: dict[int, np.ndarray]) -> dict[str, Any]:
        """The loop as a checkpoint's ``"loop"`` entry (envs pickled; see :func:`~precondrl.agents.runio.dump_state`)."""
        return {"env_steps": env_steps, "next_train": self.next_train, "next_refresh": self.next_refresh,
                "next_log": self.next_log, "next_ck": self.next_ck, "checkpoint_every": checkpoint_every,
                "losses": list(self.losses), "tables": tables,
                "envs": dump_state({"envs": self.envs, "obs": self.obs, "stage": self.stage}, "the training envs")}


class GNNHERTrainer:
    """Train the GNN + HER navigation policy under a placement (see the module docstring).

    Args:
        config: the hyper-parameters.
        network: a StreetNetwork (default: ``load_network(config.graph)``).
        run_dir: where ``config.json``, ``metrics.jsonl`` and ``checkpoint.pt`` go (None: nothing written).
        resume: continue from ``run_dir/checkpoint.pt`` when it exists.

    Raises:
        GNNConfigError: a bad config, or a checkpoint whose config differs in a training-relevant field.
    """

    def __init__(
        self,
        config: GNNHERConfig,
        *,
        network: Any = None,
        run_dir: str | os.PathLike[str] | None = None,
        resume: bool = True,
    ) -> None:
        config.validate()
        self.config = c = config
        torch.set_num_threads(int(c.threads))
        self.network = load_network(c.graph) if network is None else load_network(network)
        net = self.network
        self.graph = GraphTensors(net, cost_unit=c.cost_unit)
        self.split = split_nodes(net, held_out_fraction=c.held_out_fraction, seed=c.split_seed)
        pool = np.zeros(net.n_nodes, dtype=bool)
        pool[[net.index(v) for v in self.split.train]] = True
        self.goal_pool = pool
        self.sampler = train_trip_sampler(net, self.split)
        self.rng = np.random.default_rng(c.seed)
        self.torch_gen = torch.Generator().manual_seed(c.seed)
        torch.manual_seed(c.seed)
        self.model, self.target = self._make_model(), self._make_model()
        self.target.load_state_dict(self.model.state_dict())
        self.target.requires_grad_(False)
        self.optim = torch.optim.Adam(self.model.parameters(), lr=c.lr)
        self.replay = HERReplay(c.buffer_size, net.n_nodes, net.max_degree, goal_pool=pool)
        self.bn = make_bn(net)
        self.structural_ids = list(self.bn.structural_ids)  # SL's rare random structural actions
        self.p_head: nn.Module | None = None
        self.labeler: SLLabeler | None = None
        if c.placement == "sl":
            self.labeler = SLLabeler(self.bn)
            self.p_dim = self.bn.feature_dim
            self.p_head = make_p_head(self.p_dim, len(self.bn.structural))
            self.p_optim = torch.optim.Adam(self.p_head.parameters(), lr=c.sl_lr)
            self.p_x = np.zeros((c.sl_buffer, self.p_dim), dtype=np.float32)
            self.p_y = np.zeros(c.sl_buffer, dtype=np.int64)
            self.p_n = 0
        self.policy = QTablePolicy(self.model, self.graph)
        self.env_steps = 0
        self.updates = 0
        self.episodes = 0
        self.successes: list[float] = []
        self.wall_s = 0.0
        self._loop: dict[str, Any] | None = None  # train()'s state at the last checkpoint taken inside it
        self.run_dir = None if run_dir is None else Path(run_dir)
        if self.run_dir is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            ck = self.run_dir / CHECKPOINT
            if resume and ck.exists():
                self._load(ck)
            else:
                (self.run_dir / CONFIG).write_text(json.dumps(asdict(c), indent=2, sort_keys=True))

    def _make_model(self) -> GoalValueNet:
        c = self.config
        if c.arch == "vin":
            return GoalVIN(c.hidden, c.iterations, backup=c.vin_backup)
        if c.arch == "metric":
            if c.refine:
                return GoalRefinedMetricGNN(c.hidden, c.iterations, c.embed, c.refine, c.lap_pe)
            return GoalMetricGNN(c.hidden, c.iterations, c.embed, c.lap_pe, c.move_head)
        return GoalGNN(c.hidden, c.iterations, c.grad_iterations)

    def _make_envs(self) -> list[Any]:
        c = self.config
        seeds = self.rng.integers(2**31 - 1, size=c.n_envs)
        kind: Any = _ENV_KIND[c.placement]
        return [make_env(kind, graph=self.network, trips=self.sampler, horizon=c.horizon, seed=int(s)) for s in seeds]

    def epsilon(self) -> float:
        """The exploration probability at the current ``env_steps`` (linear from ``eps_start`` to ``eps_end``)."""
        c = self.config
        frac = min(1.0, self.env_steps / max(1.0, c.eps_fraction * c.steps))
        return c.eps_start + frac * (c.eps_end - c.eps_start)

    # ------------------------------------------------------------------ the training loop
    def train(self, steps: int | None = None, *, callback: Callable[[GNNHERTrainer], None] | None = None) -> GNNHERTrainer:
        """Collect and learn until ``env_steps >= steps`` (default ``config.steps``); resumable.

        Each round steps every env once, then runs what is due: a refresh of the acting tables, a
        training round, a log row, a checkpoint (only with a run directory), ``callback(self)``.

        Raises:
            GNNConfigError: ``steps`` < 1.
        """
        c = self.config
        total = c.steps if steps is None else int(steps)
        if total < 1:
            raise GNNConfigError(f"steps must be >= 1, got {steps!r}")
        if self.run_dir is not None:  # rows a killed run logged after its checkpoint are trained again
            truncate_metrics(self.run_dir / METRICS, self.env_steps, key="env_steps")
        loop = self._resumed_loop() or self._new_loop()
        self._loop = None
        t0 = time.time()
        while self.env_steps < total:
            self._step_envs(loop)
            if self.env_steps >= loop.next_refresh:
                self.policy.clear()
                loop.next_refresh += c.table_refresh
            while self.env_steps >= loop.next_train:  # a round steps n_envs envs: train_every < n_envs runs several
                loop.next_train += c.train_every
                self._train_round(loop.losses)
            if self.env_steps >= loop.next_log:
                loop.next_log += c.log_every
                self._log(loop.losses, time.time() - t0)
                loop.losses = []
            if self.env_steps >= loop.next_ck and self.run_dir is not None:
                loop.next_ck += c.checkpoint_every
                t0 = self._checkpoint(loop, t0)
            if callback is not None:
                callback(self)
        for stage in loop.stage:  # unfinished episodes still teach navigation
            self.replay.add_episode(*stage)
        self._loop = None  # the final checkpoint ends the loop: a later train() starts a new one
        self.wall_s += time.time() - t0
        self.policy.clear()
        if self.run_dir is not None:
            self.save()
        return self

    def _new_loop(self) -> _Loop:
        c = self.config
        envs = self._make_envs()
        return _Loop(envs, [e.reset()[0] for e in envs], [[[], [], [], []] for _ in envs],
                     next_train=self.env_steps + c.train_every, next_refresh=self.env_steps + c.table_refresh,
                     next_log=self.env_steps + c.log_every, next_ck=self.env_steps + c.checkpoint_every, losses=[])

    def _resumed_loop(self) -> _Loop | None:
        """The loop a checkpoint taken inside :meth:`train` saved, to go on exactly where it was (or None)."""
        saved = self._loop if self._loop is not None and self._loop["env_steps"] == self.env_steps else None
        restored = load_state(saved["envs"], "the training envs") if saved is not None else None
        if saved is None or restored is None:
            return None
        c = self.config
        same = saved["checkpoint_every"] == c.checkpoint_every  # a resume may change only when it writes
        self.policy.restore(saved["tables"])
        return _Loop(restored["envs"], restored["obs"], restored["stage"], next_train=saved["next_train"],
                     next_refresh=saved["next_refresh"], next_log=saved["next_log"],
                     next_ck=saved["next_ck"] if same else self.env_steps + c.checkpoint_every,
                     losses=list(saved["losses"]))

    def _step_envs(self, loop: _Loop) -> None:
        """One lockstep round: every env moves once towards its leg's goal; finished episodes go to the replay."""
        eps = self.epsilon()
        raw = [_raw_obs(ob) for ob in loop.obs]
        nav_only = self.config.placement == "sv"
        goals = [int(o[1]) if nav_only else int(target_node(o)) for o in raw]  # an SV leg's goal, or g*'s node
        self.policy.precompute(goals)  # one batched forward for this round's new goals
        for i, env in enumerate(loop.envs):
            here, goal = int(raw[i][0]), goals[i]
            action = self._choose(env, loop.obs[i], here, goal, eps)
            ob2, _, term, trunc, info = env.step(action)
            self.env_steps += 1
            there = int(_raw_obs(ob2)[0])
            if there != here and action < self.network.max_degree and here != goal:
                for lst, val in zip(loop.stage[i], (here, action, there, goal), strict=True):
                    lst.append(val)
            reached_leg = nav_only and there == goal
            if term or trunc or reached_leg:
                self.replay.add_episode(*loop.stage[i])
                loop.stage[i] = [[], [], [], []]
                self.episodes += 1
                self.successes.append(float(bool(info.get("success", False)) or reached_leg))
                ob2, _ = env.reset()
            loop.obs[i] = ob2

    def _choose(self, env: Any, ob: Any, here: int, goal: int, eps: float) -> int:
        """The env action at node ``here``: epsilon-greedy on the goal's Q table (SL: joint with P_psi)."""
        tab = self.policy.table(goal)[here]
        deg = int(self.network.degree[here])
        slot = int(self.rng.integers(deg)) if self.rng.random() < eps else int(np.argmax(tab))
        if self.labeler is None:
            return slot
        self._store_label(env, ob)
        action = self.sl_action(ob, tab) if self.rng.random() >= eps else slot
        if self.rng.random() < eps * 0.1:  # rare structural exploration
            action = int(self.rng.choice(self.structural_ids))
        return action

    def _store_label(self, env: Any, ob: Any) -> None:
        """P_psi's training pair for this step: (phi, sigma) and the BN's label."""
        assert self.labeler is not None
        j = self.p_n % self.config.sl_buffer
        self.p_x[j] = ob["precond"][: self.p_dim]
        self.p_y[j] = self.labeler(env.get_wrapper_attr("evaluation"))
        self.p_n += 1

    def _train_round(self, losses: list[float]) -> None:
        """P_psi's steps (SL, from its first label on) and the TD steps (once the replay holds enough)."""
        c = self.config
        if self.p_head is not None and self.p_n > 0:
            for _ in range(c.sl_updates_per_train):
                self._sl_update()
        if len(self.replay) >= c.learning_starts:
            for _ in range(c.updates_per_train):
                losses.append(self._td_update())

    def _checkpoint(self, loop: _Loop, t0: float) -> float:
        """Save with the loop's state; returns the new start of the wall-clock interval."""
        self.wall_s += time.time() - t0
        t0 = time.time()
        self._loop = loop.to_checkpoint(self.env_steps, self.config.checkpoint_every, self.policy.cached())
        self.save()
        self._loop = None
        return t0

    # ------------------------------------------------------------------ learning
    def _q_tables(self, goals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Online Q (with gradients) and target Q (without) for ``goals``; the VIN's online move costs."""
        if isinstance(self.model, GoalVIN) and isinstance(self.target, GoalVIN):  # one planning loop for both nets
            c_hat, c_t = self.model.move_costs(self.graph), self.target.move_costs(self.graph)
            v, v_t = vin_values(self.graph, goals, [self.model, self.target], [c_hat, c_t])
            q = self.model.q_values(self.graph, goals, values=v, c_hat=c_hat)
            q_t = self.target.q_values(self.graph, goals, values=v_t, c_hat=c_t).detach()
            return q, q_t, c_hat
        q = self.model.q_values(self.graph, goals)
        with torch.no_grad():
            q_t = self.target.q_values(self.graph, goals)
        return q, q_t, None

    def _td_loss(self, batch: GoalBatch, q: torch.Tensor, v_next: torch.Tensor) -> torch.Tensor | None:
        """Mean over goals of the Huber TD loss on each goal's transitions (None if no goal has one)."""
        c = self.config
        losses = []
        for i in range(len(batch.goals)):
            n, k, m = (torch.as_tensor(a) for a in (batch.node[i], batch.slot[i], batch.nxt[i]))
            g = int(batch.goals[i])
            cost = self.graph.cost[n, k]
            target = -cost + torch.where(m == g, torch.zeros(()), v_next[i, m])
            r = batch.reach[i] if c.return_bound and batch.reach else 0
            if r > 0:  # the stretch's real return to g bounds Q* from below (deterministic moves)
                ret = -torch.flip(torch.cumsum(torch.flip(cost[:r], (0,)), 0), (0,))
                target[:r] = torch.maximum(target[:r], ret)
            keep = n != g  # transitions leaving the goal are post-terminal
            n, k, target = n[keep], k[keep], target[keep]
            if n.numel() == 0:
                continue
            losses.append(nn.functional.huber_loss(q[i, n, k], target, delta=c.huber_delta, reduction="mean"))
        return torch.stack(losses).mean() if losses else None

    def _td_update(self) -> float:
        c = self.config
        batch = self.replay.sample(self.rng, c.goals_per_batch, her_ratio=c.her_ratio, uniform_per_goal=c.uniform_per_goal,
                                   sweep=c.sweep)
        goals = torch.as_tensor(batch.goals)
        q, q_t, c_hat = self._q_tables(goals)
        with torch.no_grad():
            a_star = q.detach().argmax(dim=-1)  # double DQN: online argmax, target value
            v_next = q_t.gather(-1, a_star[..., None]).squeeze(-1)  # (B, N)
        loss = self._td_loss(batch, q, v_next)
        if loss is None:
            return float("nan")
        if c.cost_loss > 0 and isinstance(self.model, GoalVIN):  # reward model: c_hat against the observed rewards
            n = torch.as_tensor(np.concatenate(batch.node))
            k = torch.as_tensor(np.concatenate(batch.slot))
            moved = (self.model.move_costs(self.graph) if c_hat is None else c_hat)[n, k]
            loss = loss + c.cost_loss * nn.functional.mse_loss(moved, self.graph.cost[n, k])
        self.optim.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.model.parameters(), c.grad_clip)
        self.optim.step()
        self.updates += 1
        if self.updates % c.target_every == 0:
            self.target.load_state_dict(self.model.state_dict())
        return float(loss.detach())

    def _sl_update(self) -> None:
        c = self.config
        assert self.p_head is not None
        size = min(self.p_n, c.sl_buffer)
        idx = self.rng.integers(size, size=min(c.sl_batch, size))
        x = torch.as_tensor(self.p_x[idx])
        y = torch.as_tensor(self.p_y[idx])
        loss = nn.functional.cross_entropy(self.p_head(x), y)
        self.p_optim.zero_grad()
        loss.backward()
        self.p_optim.step()

    def sl_action(self, obs: dict[str, np.ndarray], nav_slot_q: np.ndarray) -> int:
        """SL's joint argmax over (nav slots, pickup, dropoff) from Q / T and P_psi (no mask)."""
        assert self.p_head is not None
        d = self.network.max_degree
        nav = torch.as_tensor(np.where(np.isfinite(nav_slot_q), nav_slot_q / self.config.sl_temperature, -1e9), dtype=torch.float32)
        feat = torch.as_tensor(np.asarray(obs["precond"][: self.p_dim], dtype=np.float32))
        with torch.no_grad():
            j = int(joint_logits(nav[:d], self.p_head(feat)).argmax())
        return joint_to_env_action(self.bn, j)

    def _log(self, losses: list[float], elapsed: float) -> None:
        recent = self.successes[-200:]
        row = {
            "env_steps": self.env_steps,
            "updates": self.updates,
            "episodes": self.episodes,
            "train_success": float(np.mean(recent)) if recent else float("nan"),
            "loss": float(np.nanmean(losses)) if losses else float("nan"),
            "epsilon": self.epsilon(),
            "wall_s": self.wall_s + elapsed,
        }
        if self.run_dir is not None:
            with open(self.run_dir / METRICS, "a") as f:
                write_metrics_row(row, f)

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
        """Everything a resume needs: nets, optimisers, replay, RNG states, counters (and the loop's state)."""
        state: dict[str, Any] = {
            "config": asdict(self.config),
            "model": self.model.state_dict(),
            "target": self.target.state_dict(),
            "optim": self.optim.state_dict(),
            "replay": self.replay.state_dict(),
            "rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "counters": {"env_steps": self.env_steps, "updates": self.updates, "episodes": self.episodes, "wall_s": self.wall_s},
            "successes": self.successes[-1000:],
        }
        if self._loop is not None and self._loop["env_steps"] == self.env_steps:
            state["loop"] = self._loop
        if self.p_head is not None:
            state["p_head"] = self.p_head.state_dict()
            state["p_optim"] = self.p_optim.state_dict()
            state["p_data"] = {"x": self.p_x, "y": self.p_y, "n": self.p_n}
        return state

    def save(self, path: str | os.PathLike[str] | None = None) -> Path:
        """Write the checkpoint atomically (default ``run_dir/checkpoint.pt``).

        Raises:
            GNNConfigError: no ``path`` and no run directory.
        """
        if path is None:
            if self.run_dir is None:
                raise GNNConfigError("no run_dir: pass a path to save()")
            path = self.run_dir / CHECKPOINT
        p = Path(path)
        atomic_write(p, lambda tmp: torch.save(self.state_dict(), tmp))
        return p

    _RELEVANT = ("placement", "graph", "arch", "hidden", "iterations", "grad_iterations", "cost_unit", "buffer_size",
                 "held_out_fraction", "split_seed", "seed")

    def _load(self, path: Path) -> None:
        try:
            state = torch.load(path, weights_only=False)
            old = state["config"]
        except Exception as e:  # noqa: BLE001  (truncated zip, garbage bytes)
            raise checkpoint_error(path, e) from e
        defaults = GNNHERConfig()  # fields added after a checkpoint was written take their defaults
        diff = [k for k in self._RELEVANT if old.get(k, getattr(defaults, k)) != getattr(self.config, k)]
        if diff:
            raise GNNConfigError(f"checkpoint {path} was made with a different config ({', '.join(diff)}); use another run dir")
        self.model.load_state_dict(state["model"])
        self.target.load_state_dict(state["target"])
        self.optim.load_state_dict(state["optim"])
        self.replay.load_state_dict(state["replay"])
        self.rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        cnt = state["counters"]
        self.env_steps, self.updates = int(cnt["env_steps"]), int(cnt["updates"])
        self.episodes, self.wall_s = int(cnt["episodes"]), float(cnt["wall_s"])
        self.successes = list(state["successes"])
        if self.p_head is not None and "p_head" in state:
            self.p_head.load_state_dict(state["p_head"])
            self.p_optim.load_state_dict(state["p_optim"])
            self.p_x, self.p_y, self.p_n = state["p_data"]["x"], state["p_data"]["y"], int(state["p_data"]["n"])
        self.policy.clear()
        self._loop = state.get("loop")  # None in a final checkpoint, or one from before the loop was kept
