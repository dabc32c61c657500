"""Goal-conditioned GNN + HER navigation policy for street-graph routing (paper section "beyond embodied").

One forward pass of :class:`GoalGNN` for a goal node ``g`` yields ``Q(n, k | g)`` for *every* node
``n`` and out-edge slot ``k`` of the graph, so acting is a table lookup for a whole leg and a
training minibatch computes each goal's embedding once (transitions are grouped by goal).

Architecture (a recurrent, shared-weight message-passing net over the reversed street graph):

* **Inputs** (geometry only; nothing encodes a shortest path): per node the normalised lon/lat,
  in/out degree, mean out-edge length; relative to the goal the offset ``(dx, dy)`` and the
  straight-line distance (km), and a goal indicator. Per out-edge: its length, heading and its
  straight-line progress towards the goal.
* **Encoder** ``h0 = MLP(node features)``; an edge embedding is computed once per forward.
* **Propagation**: ``iterations`` applications of one layer (shared weights):
  ``msg(n <- m) = relu(A h_m + C h_n + E e_nm)`` over the out-neighbours ``m`` of ``n``
  (value flows backwards along streets), aggregated by masked max and mean, then
  ``h_n <- LayerNorm(h_n + MLP([h_n, max, mean, h0_n]))`` (the encoding is recalled every step).
  Information travels one hop per iteration, so ``iterations`` is the receptive field in hops
  (Astoria: 35 % of the held-out legs' shortest routes have more than 24 hops, the longest 57; the
  straight-line baseline below covers what lies beyond it). ``grad_iterations`` truncates
  backpropagation to the last iterations, so a deep receptive field costs mostly no-grad passes.
* **Readout** (afterstate form): ``V(m | g) = -d_line(m, g) - softplus(MLP(h_m))`` (the true
  remaining distance is never below the straight line), ``V(g | g) = 0`` (terminal), and
  ``Q(n, k | g) = -c(n, k) + V(nbr(n, k) | g)`` with ``c`` the edge length in ``cost_unit`` metres;
  invalid slots are ``-inf``.

``arch="metric"`` swaps in :class:`~precondrl.agents.metric_gnn.GoalMetricGNN`, the taxi's paper rows: the
same kind of learned message passing, but goal-independent node embeddings and a learned quasimetric between
them as the value, initialised at the straight-line distance between the nodes' positions (inputs: positions,
degrees, move lengths and headings; no distance to the goal, no route).

``arch="vin"`` swaps in :class:`GoalVIN`, a value-iteration graph network (GVIN): the same inputs,
but the propagation is a built-in max-plus Bellman backup over a learned move-cost model, so what it
learns is the cost of a move, not the routing algorithm (see its docstring). ``cost_loss`` > 0 adds a
reward-model loss for it (``c_hat`` regressed on the sampled moves' observed rewards, as model-based
agents learn their reward model); 0 trains it by the TD loss alone.

Training (:class:`GNNHERTrainer`): DQN with double-Q targets on (node, slot, next node, goal)
transitions, reward ``-edge_length / cost_unit``, termination on reaching the goal, a hard-synced
target network, epsilon-greedy exploration and a Huber loss. ``n_envs`` envs step in lockstep;
each acts greedily from its goal's cached Q table (one no-grad forward per goal), and the cache is
refreshed every ``table_refresh`` env steps (a lagged actor). A gradient step runs every
``train_every`` env steps on ``goals_per_batch`` goals: one online and one target forward per goal.
:class:`HERReplay` relabels with the
``future`` strategy (an achieved node later in the same episode); relabelled goals are restricted
to ``goal_pool`` (the training endpoints) so held-out endpoints never become training goals. Each
goal in a minibatch is trained on its HER segment plus ``uniform_per_goal`` transitions drawn from
the whole buffer (valid: the reward does not depend on the goal except through termination),
or with ``sweep`` on every distinct move stored so far (one forward already values every node, so
a goal's full Bellman backup over the known moves is nearly free). With ``return_bound`` the TD
target of a stretch that really reached its goal is never below that stretch's return (moves are
deterministic, so the return bounds ``Q*`` from below): long routes teach in one update what
one-step backups would take tens of target syncs to carry.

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
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import torch
from torch import nn

from precondrl.agents.runio import atomic_write, checkpoint_error, dump_state, load_state, truncate_metrics
from precondrl.core.errors import PrecondError

__all__ = [
    "GNNConfigError",
    "GNNHERConfig",
    "GNNHERTrainer",
    "GoalBatch",
    "GoalGNN",
    "GoalVIN",
    "GoalValueNet",
    "GraphTensors",
    "HERReplay",
    "QTablePolicy",
    "vin_values",
]

CHECKPOINT = "checkpoint.pt"
CONFIG = "config.json"
METRICS = "metrics.jsonl"


class GNNConfigError(PrecondError, ValueError):
    """A bad configuration value or input to the GNN agent (the message names it and the fix)."""


# ---------------------------------------------------------------------------------------------- graph
class GraphTensors:
    """A :class:`~precondrl.domains.astoria.StreetNetwork` compiled to dense torch tables.

    Attributes:
        n_nodes, n_slots: graph size and move slots ``D`` (max out-degree).
        nbr: ``(N, D)`` long out-neighbour indices, padded with the node itself.
        mask: ``(N, D)`` bool valid slots.
        cost: ``(N, D)`` float edge lengths in ``cost_unit`` metres (0 past the degree).
        static: ``(N, F_s)`` static node features.
        pos_km: ``(N, 2)`` planar node positions in km (equirectangular around the graph centre).
        heading: ``(N, D, 2)`` unit heading of each out-edge.

    Args:
        network: the street network.
        cost_unit: metres per unit of cost (reward scale).
    """

    n_static = 5
    n_goal = 4
    n_edge = 4

    def __init__(self, network: Any, *, cost_unit: float = 100.0) -> None:
        if not hasattr(network, "neighbors") or not hasattr(network, "lengths"):
            raise GNNConfigError(f"GraphTensors needs a StreetNetwork, got {type(network).__name__}")
        if not cost_unit > 0:
            raise GNNConfigError(f"cost_unit must be > 0 metres, got {cost_unit!r}")
        self.cost_unit = float(cost_unit)
        nb = np.asarray(network.neighbors)
        n, d = nb.shape
        self.n_nodes, self.n_slots = int(n), int(d)
        valid = nb >= 0
        self_idx = np.repeat(np.arange(n)[:, None], d, axis=1)
        nbr = np.where(valid, nb, self_idx)
        lengths = np.where(valid, np.asarray(network.lengths), 0.0)
        x, y = np.asarray(network.x, dtype=np.float64), np.asarray(network.y, dtype=np.float64)
        if getattr(network, "geographic", True):
            lat0 = math.radians(float(np.mean(y)))
            px = np.radians(x - x.mean()) * math.cos(lat0) * 6371.0088
            py = np.radians(y - y.mean()) * 6371.0088
        else:
            px, py = (x - x.mean()) / 1000.0, (y - y.mean()) / 1000.0
        pos = np.stack([px, py], axis=1)
        span = float(max(np.abs(pos).max(), 1e-6))
        indeg = np.bincount(nb[valid], minlength=n)
        outdeg = valid.sum(1)
        mean_len = lengths.sum(1) / np.maximum(outdeg, 1) / self.cost_unit
        static = np.stack([px / span, py / span, outdeg / d, indeg / d, mean_len], axis=1)
        vec = pos[nbr] - pos[:, None, :]
        norm = np.linalg.norm(vec, axis=-1, keepdims=True)
        heading = np.where(norm > 0, vec / np.maximum(norm, 1e-12), 0.0)
        self.nbr = torch.as_tensor(nbr, dtype=torch.long)
        self.mask = torch.as_tensor(valid)
        self.cost = torch.as_tensor(lengths / self.cost_unit, dtype=torch.float32)
        self.static = torch.as_tensor(static, dtype=torch.float32)
        self.pos_km = torch.as_tensor(pos, dtype=torch.float32)
        self.heading = torch.as_tensor(heading, dtype=torch.float32)
        self.span_km = span
        self.km_per_unit = self.cost_unit / 1000.0
        src, slot = np.nonzero(valid)
        self.move_src = torch.as_tensor(src, dtype=torch.long)  # (E,) move start node
        self.move_slot = torch.as_tensor(slot, dtype=torch.long)  # (E,) its slot
        # PyG edge_index of value flow: from a move's end (source j) to its start (target i)
        self.value_edge_index = torch.stack([self.nbr[self.move_src, self.move_slot], self.move_src])

    def check_goals(self, goals: Any) -> torch.Tensor:
        """``goals`` as a 1-d long tensor of node indices.

        Raises:
            GNNConfigError: not 1-d, empty, or out of range.
        """
        if isinstance(goals, torch.Tensor):
            g = goals.long().reshape(-1)
        else:
            g = torch.as_tensor(np.asarray(goals), dtype=torch.long).reshape(-1)
        if g.numel() == 0:
            raise GNNConfigError("goals is empty; pass at least one goal node index")
        if int(g.min()) < 0 or int(g.max()) >= self.n_nodes:
            raise GNNConfigError(f"goal indices must be in 0..{self.n_nodes - 1}, got min {int(g.min())}, max {int(g.max())}")
        return g

    def line_units(self, goals: torch.Tensor) -> torch.Tensor:
        """``(B, N)`` straight-line distance of every node to each goal, in cost units."""
        diff = self.pos_km[None, :, :] - self.pos_km[goals][:, None, :]
        return diff.norm(dim=-1) / self.km_per_unit


# ---------------------------------------------------------------------------------------------- network
class GoalValueNet(nn.Module):
    """A goal-conditioned value net over a street graph: ``node_values`` for all nodes per goal."""

    forward_count: int  # goal value maps computed (for tests and profiling)

    def node_values(self, graph: GraphTensors, goals: Any) -> torch.Tensor:
        """``(B, N)`` values ``V(n | g)`` in cost units (0 at the goal) for each goal."""
        raise NotImplementedError

    def q_values(self, graph: GraphTensors, goals: Any, values: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, N, D)`` ``Q(n, k | g) = -c(n, k) + V(nbr(n, k) | g)``; invalid slots ``-inf``."""
        v = self.node_values(graph, goals) if values is None else values
        q = -graph.cost[None] + v[:, graph.nbr]
        return q.masked_fill(~graph.mask[None], float("-inf"))


class GoalGNN(GoalValueNet):
    """Goal-conditioned recurrent message-passing Q network (see the module docstring).

    Args:
        hidden: width of node states.
        iterations: applications of the shared propagation layer (receptive field in hops).
        grad_iterations: backpropagate through only the last this many iterations (0: all). The
            layer is shared, so truncated backpropagation still trains it, and a receptive field
            of the graph's hop diameter costs only a no-grad pass for the early hops.

    Raises:
        GNNConfigError: ``hidden`` or ``iterations`` < 1, or ``grad_iterations`` outside 0..iterations.
    """

    def __init__(self, hidden: int = 32, iterations: int = 32, grad_iterations: int = 0) -> None:
        super().__init__()
        if int(hidden) < 1 or int(iterations) < 1:
            raise GNNConfigError(f"hidden and iterations must be >= 1, got {hidden!r}, {iterations!r}")
        if not 0 <= int(grad_iterations) <= int(iterations):
            raise GNNConfigError(f"grad_iterations must be in 0..iterations ({iterations}), got {grad_iterations!r}")
        self.hidden, self.iterations = int(hidden), int(iterations)
        self.grad_iterations = int(grad_iterations) or self.iterations
        h = self.hidden
        fin = GraphTensors.n_static + GraphTensors.n_goal
        self.enc = nn.Sequential(nn.Linear(fin, h), nn.ReLU(), nn.Linear(h, h))
        self.edge = nn.Linear(GraphTensors.n_edge, h)
        self.ac = nn.Linear(h, 2 * h)  # [A h_m | C h_n] in one matmul
        self.upd = nn.Sequential(nn.Linear(4 * h, h), nn.ReLU(), nn.Linear(h, h))
        self.norm = nn.LayerNorm(h)
        self.out = nn.Sequential(nn.Linear(h, h), nn.ReLU(), nn.Linear(h, 1))
        self.forward_count = 0  # goal embeddings computed (for tests and profiling)

    def node_values(self, graph: GraphTensors, goals: Any) -> torch.Tensor:
        """``(B, N)`` values ``V(n | g)`` (in cost units, <= 0; exactly 0 at the goal) for each goal."""
        g = graph.check_goals(goals)
        b, n = g.numel(), graph.n_nodes
        self.forward_count += b
        line = graph.line_units(g)  # (B, N)
        rel = (graph.pos_km[None] - graph.pos_km[g][:, None]) / graph.span_km  # (B, N, 2)
        is_goal = torch.zeros(b, n)
        is_goal[torch.arange(b), g] = 1.0
        dist_km = line * graph.km_per_unit
        feat = torch.cat(
            [graph.static[None].expand(b, -1, -1), rel, (dist_km / graph.span_km)[..., None], is_goal[..., None]], dim=-1
        )
        h = self.enc(feat)
        nbr, mask = graph.nbr, graph.mask
        progress = (line[:, nbr] - line[:, :, None]) / torch.clamp(graph.cost[None], min=1e-3)  # (B, N, D)
        efeat = torch.cat(
            [
                graph.cost[None, ..., None].expand(b, -1, -1, -1),
                graph.heading[None].expand(b, -1, -1, -1),
                progress[..., None].clamp(-1.5, 1.5),
            ],
            dim=-1,
        )
        # once per forward; padded slots get a large negative bias so relu zeroes their messages
        e = self.edge(efeat) + (~mask)[None, :, :, None].float() * -1e4  # (B, N, D, H)
        deg = mask.sum(1).clamp(min=1).float()[None, :, None]
        h0 = h
        free = self.iterations - self.grad_iterations
        if free and torch.is_grad_enabled():
            with torch.no_grad():
                h = self._propagate(h0, h0, e, deg, nbr, free)
            h = self._propagate(h, h0, e, deg, nbr, self.grad_iterations)
        else:
            h = self._propagate(h0, h0, e, deg, nbr, self.iterations)
        v = -line - nn.functional.softplus(self.out(h).squeeze(-1))
        return v.masked_fill(is_goal.bool(), 0.0)

    def _propagate(self, h: torch.Tensor, h0: torch.Tensor, e: torch.Tensor, deg: torch.Tensor, nbr: torch.Tensor,
                   steps: int) -> torch.Tensor:
        h_dim = self.hidden
        for _ in range(steps):
            ac = self.ac(h)
            msg = torch.relu(ac[..., :h_dim][:, nbr] + ac[..., None, h_dim:] + e)
            mx = msg.amax(dim=2)  # messages are >= 0 and padded ones are 0: neutral for max and sum
            mean = msg.sum(dim=2) / deg
            # h0 enters every step ("recall"): the encoder trains even through truncated backprop
            h = self.norm(h + self.upd(torch.cat([h, mx, mean, h0], dim=-1)))
        return h


VIN_BACKUPS = ("pyg", "gather")  # GoalVIN's max-plus backup implementations (same numbers)


def _max_plus_conv() -> nn.Module:
    """A PyTorch Geometric ``MessagePassing`` layer: ``V(i) <- max_{j in out(i)} V(j) - c(i -> j)``.

    ``forward(v, edge_index, cost)``: values ``(N, C)``, value-flow edges, costs ``(E, C)`` (one per channel).
    """
    try:
        from torch_geometric.nn import MessagePassing
    except ImportError:
        raise GNNConfigError("GoalVIN needs PyTorch Geometric: pip install 'precondrl[graph]'") from None

    class MaxPlusBackup(MessagePassing):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__(aggr="max")

        def forward(self, v: torch.Tensor, edge_index: torch.Tensor, cost: torch.Tensor) -> torch.Tensor:
            return self.propagate(edge_index, v=v, cost=cost)  # type: ignore[no-any-return]

        def message(self, v_j: torch.Tensor, cost: torch.Tensor) -> torch.Tensor:
            return v_j - cost

    return MaxPlusBackup()


class _FixedPointRoutes(torch.autograd.Function):
    """Identity on the converged values ``V* = B(V*, c_hat)``, with their exact gradient w.r.t. ``c_hat``.

    At the fixed point every node's value is minus the summed cost of its best route, so
    ``dV(n)/dc_hat(m, k) = -1`` when move ``(m, k)`` lies on ``n``'s route: the backward pass pushes
    each node's incoming gradient down the shortest-route tree to the goal (one scatter-add per
    tree level) instead of replaying every backup through autograd. Same numbers as backprop
    through the unrolled backups (which splits a gradient among exactly tied routes; costs are
    continuous, so ties do not occur in practice).
    """

    @staticmethod
    def forward(ctx: Any, c_hat: torch.Tensor, v: torch.Tensor, nbr: torch.Tensor, mask: torch.Tensor,
                at_goal: torch.Tensor) -> torch.Tensor:
        n = v.shape[0]
        best = (v[nbr] - c_hat.masked_fill(~mask, float("inf"))[..., None]).argmax(dim=1)  # (N, B) route slots
        succ = torch.gather(nbr, 1, best).masked_fill(at_goal, n)  # next node on each route; goals -> a sink row
        ctx.save_for_backward(best, succ, at_goal)
        ctx.n_slots = nbr.shape[1]
        return v.clone()

    @staticmethod
    def backward(ctx: Any, grad_v: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        best, succ, at_goal = ctx.saved_tensors
        n, b = grad_v.shape
        flow = grad_v.clone()  # total gradient of all routes through each node
        wave = grad_v
        for _ in range(n):  # a route has fewer than N moves
            wave = torch.zeros(n + 1, b, dtype=grad_v.dtype).scatter_add_(0, succ, wave)[:n]
            if not bool(wave.any()):
                break
            flow += wave
        grad_c = torch.zeros(n, ctx.n_slots, dtype=grad_v.dtype).scatter_add_(1, best, -flow.masked_fill(at_goal, 0.0))
        return grad_c, None, None, None, None


class GoalVIN(GoalValueNet):
    """A value-iteration graph network (GVIN, Niu et al. 2018): learned move costs, max-plus propagation.

    ``c_hat(n, k) = softplus(MLP(edge features))`` (the edge's length and heading and both end nodes'
    static features; nothing goal- or route-specific) is a learned cost per move; a value map starts
    from a learned straight-line heuristic ``V_0(n | g) = -a d_line(n, g) - b`` and is propagated by
    ``iterations`` Bellman backups ``V(n) <- max_k [-c_hat(n, k) + V(nbr(n, k))]``, ``V(g | g) = 0``,
    over the reversed street graph, stopping early at the exact fixed point. Nodes within
    ``iterations`` moves of the goal get the value of their best route under ``c_hat``; only
    ``c_hat`` and the heuristic are learned, from the TD targets like :class:`GoalGNN`. The planning
    step is built into the architecture (as in a value iteration network): what this net learns is
    the cost model, not the algorithm. The backup is a PyTorch Geometric ``MessagePassing`` layer
    with max aggregation (goals batched as channels); at the fixed point the gradient is taken
    directly (:class:`_FixedPointRoutes`) instead of through every backup.

    Args:
        hidden: width of the cost MLP.
        iterations: Bellman backups per forward (at least the longest route's moves: 57 on Astoria).
        backup: ``"pyg"`` (the PyG layer over the edge list) or ``"gather"`` (the same backup as one
            gather and a max over the padded slot-major ``(D, N, C)`` table: the same numbers, 3-4x
            faster per backup on CPU for a street graph's small max degree).
        implicit_grad: when the backups reach their fixed point, differentiate it directly
            (:class:`_FixedPointRoutes`: the exact gradient, without backprop through every backup).

    Raises:
        GNNConfigError: ``hidden`` or ``iterations`` < 1, or an unknown ``backup``.
    """

    def __init__(self, hidden: int = 32, iterations: int = 80, *, backup: str = "pyg", implicit_grad: bool = True) -> None:
        super().__init__()
        if int(hidden) < 1 or int(iterations) < 1:
            raise GNNConfigError(f"hidden and iterations must be >= 1, got {hidden!r}, {iterations!r}")
        if backup not in VIN_BACKUPS:
            raise GNNConfigError(f"backup must be one of {VIN_BACKUPS}, got {backup!r}")
        self.hidden, self.iterations, self.backup_kind = int(hidden), int(iterations), backup
        self.implicit_grad = bool(implicit_grad)
        fin = 3 + 2 * GraphTensors.n_static
        self.cost_net = nn.Sequential(nn.Linear(fin, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        self.heuristic = nn.Parameter(torch.zeros(2))  # softplus -> (a - 1, b) of V_0
        self.backup = _max_plus_conv()
        self.forward_count = 0
        self.last_iterations = 0  # backups the last forward ran before its fixed point

    def move_costs(self, graph: GraphTensors) -> torch.Tensor:
        """``(N, D)`` learned move costs (>= 0; padded slots are masked by the caller)."""
        feat = torch.cat([graph.cost[..., None], graph.heading, graph.static[:, None, :].expand(-1, graph.n_slots, -1),
                          graph.static[graph.nbr]], dim=-1)
        # a sharp softplus: positive costs (no negative cycles) that are linear in the MLP above ~0.1 units
        return nn.functional.softplus(self.cost_net(feat).squeeze(-1), beta=10.0)

    def node_values(self, graph: GraphTensors, goals: Any, *, c_hat: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, N)`` values; ``c_hat`` reuses this net's :meth:`move_costs` if already computed."""
        return vin_values(graph, goals, [self], None if c_hat is None else [c_hat])[0]

    def initial_values(self, graph: GraphTensors, goals: torch.Tensor, at_goal: torch.Tensor) -> torch.Tensor:
        """``(N, B)`` the straight-line heuristic ``V_0`` the backups start from (0 at each goal)."""
        a, bias = nn.functional.softplus(self.heuristic)
        return (-(1.0 + a) * graph.line_units(goals) - bias).T.masked_fill(at_goal, 0.0)

    def _iterate(self, graph: GraphTensors, v: torch.Tensor, c_hat: torch.Tensor,
                 at_goal: torch.Tensor) -> tuple[torch.Tensor, bool]:
        """Up to ``iterations`` backups from ``v`` (N, C) under per-channel costs ``c_hat`` (N, D, C);
        ``True`` if they reached the exact fixed point."""
        if self.backup_kind == "pyg":
            cost = c_hat[graph.move_src, graph.move_slot]  # (E, C)

            def step(v: torch.Tensor) -> torch.Tensor:
                return self.backup(v, graph.value_edge_index, cost)  # type: ignore[no-any-return]
        else:
            # slot-major (D, N, C): the max runs over D contiguous slabs, about 3x faster than over dim 1
            cost_pad = c_hat.masked_fill(~graph.mask[..., None], float("inf")).transpose(0, 1).contiguous()
            flat, shape = graph.nbr.T.reshape(-1), (graph.n_slots, graph.n_nodes, -1)

            def step(v: torch.Tensor) -> torch.Tensor:
                return (v.index_select(0, flat).view(shape) - cost_pad).amax(dim=0)
        for i in range(self.iterations):
            nv = step(v).masked_fill(at_goal, 0.0)
            if torch.equal(nv, v):
                self.last_iterations = i
                return v, True
            v = nv
        self.last_iterations = self.iterations
        return v, False

    def q_values(self, graph: GraphTensors, goals: Any, values: torch.Tensor | None = None, *,
                 c_hat: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, N, D)`` ``Q(n, k | g) = -c_hat(n, k) + V(nbr(n, k) | g)``: the net's own cost model, so
        acting greedily follows the route its value map was planned on (the TD target still uses the
        real reward)."""
        c = self.move_costs(graph) if c_hat is None else c_hat
        v = self.node_values(graph, goals, c_hat=c) if values is None else values
        q = -c[None] + v[:, graph.nbr]
        return q.masked_fill(~graph.mask[None], float("-inf"))


def vin_values(graph: GraphTensors, goals: Any, nets: Sequence[GoalVIN],
               c_hats: Sequence[torch.Tensor] | None = None) -> list[torch.Tensor]:
    """``(B, N)`` values of each :class:`GoalVIN` for the same goals, planned in one batched loop.

    The nets' channels run side by side (e.g. the online and the target net of a TD update: one
    loop instead of two); each keeps its own exact values and, where its costs carry gradients,
    its exact fixed-point gradient. ``c_hats``: each net's :meth:`GoalVIN.move_costs`, if computed.
    """
    g = graph.check_goals(goals)
    b = g.numel()
    at_goal = torch.zeros(b, graph.n_nodes, dtype=torch.bool)
    at_goal[torch.arange(b), g] = True
    at_goal = at_goal.T  # (N, B): goals as channels
    costs = [n.move_costs(graph) for n in nets] if c_hats is None else list(c_hats)
    v0 = [n.initial_values(graph, g, at_goal) for n in nets]
    for n in nets:
        n.forward_count += b

    def per_channel(c: torch.Tensor) -> torch.Tensor:
        return c[..., None].expand(-1, -1, b)  # (N, D) -> (N, D, B)

    with torch.no_grad():
        stacked = torch.cat([per_channel(c) for c in costs], dim=-1)  # (N, D, K B)
        v_all, done = nets[0]._iterate(graph, torch.cat(v0, dim=1), stacked, at_goal.repeat(1, len(nets)))
    out = []
    for i, (net, c) in enumerate(zip(nets, costs, strict=True)):
        v = v_all[:, i * b:(i + 1) * b]
        if torch.is_grad_enabled() and (c.requires_grad or v0[i].requires_grad):
            if done and net.implicit_grad:
                v = _FixedPointRoutes.apply(c, v, graph.nbr, graph.mask, at_goal)
            else:  # no fixed point within `iterations` (or asked for): backprop through every backup
                v, _ = net._iterate(graph, v0[i], per_channel(c), at_goal)
        out.append(v.T)
    return out



# ---------------------------------------------------------------------------------------------- replay
@dataclass
class GoalBatch:
    """A minibatch grouped by goal: ``goals[i]`` is trained on transitions ``node[i], slot[i], nxt[i]``.

    ``reach[i] > 0`` says that the first ``reach[i]`` transitions of goal ``i`` are one contiguous
    stretch of a real episode that ends on the goal (its return is a lower bound of ``Q*``).
    """

    goals: np.ndarray
    node: list[np.ndarray]
    slot: list[np.ndarray]
    nxt: list[np.ndarray]
    n_relabelled: int = 0
    reach: list[int] = field(default_factory=list)


class HERReplay:
    """Ring buffer of navigation transitions with episode-aware HER (``future``) relabelling.

    Transitions of one episode are added together (:meth:`add_episode`) so an episode is contiguous;
    each remembers the absolute index one past its episode's end.

    It also keeps the set of distinct moves ever stored (``(node, slot) -> next node``; street moves
    are deterministic), so a goal can be trained on every move seen so far (``sample(sweep=True)``):
    one GNN forward per goal already yields values for every node, so a full Bellman sweep over the
    known moves costs little more than a few transitions.

    Args:
        capacity: maximum transitions kept (oldest dropped first).
        n_nodes, n_slots: graph size and move slots (max out-degree; the move table grows if needed).
        goal_pool: ``(N,)`` bool: nodes allowed as (relabelled) training goals; None = all.

    Raises:
        GNNConfigError: capacity < 1.
    """

    def __init__(self, capacity: int, n_nodes: int, n_slots: int = 1, *, goal_pool: np.ndarray | None = None) -> None:
        if int(capacity) < 1 or int(n_slots) < 1:
            raise GNNConfigError(f"replay capacity and n_slots must be >= 1, got {capacity!r}, {n_slots!r}")
        if int(n_nodes) < 1:
            raise GNNConfigError(f"n_nodes must be >= 1, got {n_nodes!r}")
        self.capacity, self.n_nodes = int(capacity), int(n_nodes)
        self.move_next = np.full((self.n_nodes, int(n_slots)), -1, dtype=np.int64)  # -1: never seen
        self.node = np.zeros(self.capacity, dtype=np.int32)
        self.slot = np.zeros(self.capacity, dtype=np.int8)
        self.nxt = np.zeros(self.capacity, dtype=np.int32)
        self.goal = np.zeros(self.capacity, dtype=np.int32)
        self.ep_end = np.zeros(self.capacity, dtype=np.int64)
        self.total = 0
        pool = np.ones(self.n_nodes, dtype=bool) if goal_pool is None else np.asarray(goal_pool, dtype=bool)
        if pool.shape != (self.n_nodes,) or not pool.any():
            raise GNNConfigError(f"goal_pool must be a non-empty (n_nodes,) bool mask, got shape {pool.shape}")
        self.goal_pool = pool

    def __len__(self) -> int:
        return min(self.total, self.capacity)

    def add_episode(self, node: Sequence[int], slot: Sequence[int], nxt: Sequence[int], goal: Sequence[int]) -> None:
        """Append one episode's moves (equal-length sequences; empty is a no-op).

        Raises:
            GNNConfigError: lengths differ, or the episode is longer than the buffer.
        """
        k = len(node)
        if not (len(slot) == len(nxt) == len(goal) == k):
            raise GNNConfigError(f"episode arrays differ in length: {k}, {len(slot)}, {len(nxt)}, {len(goal)}")
        if k == 0:
            return
        if k > self.capacity:
            raise GNNConfigError(f"an episode of {k} moves does not fit a replay of capacity {self.capacity}")
        idx = (self.total + np.arange(k)) % self.capacity
        self.node[idx], self.slot[idx], self.nxt[idx], self.goal[idx] = node, slot, nxt, goal
        self.total += k
        self.ep_end[idx] = self.total
        width = int(np.max(slot)) + 1
        if width > self.move_next.shape[1]:  # a wider move table than declared: grow it
            grown = np.full((self.n_nodes, width), -1, dtype=np.int64)
            grown[:, : self.move_next.shape[1]] = self.move_next
            self.move_next = grown
        self.move_next[np.asarray(node), np.asarray(slot)] = nxt

    def _at(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.node[idx], self.slot[idx], self.nxt[idx]

    def moves(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every distinct move stored so far: ``(node, slot, next)`` arrays."""
        n, k = np.nonzero(self.move_next >= 0)
        return n, k, self.move_next[n, k]

    def _oldest(self) -> int:
        return max(0, self.total - self.capacity)

    def sample(
        self, rng: np.random.Generator, n_goals: int, *, her_ratio: float = 0.8, uniform_per_goal: int = 256,
        max_segment: int = 256, sweep: bool = False,
    ) -> GoalBatch:
        """Draw ``n_goals`` anchor transitions; relabel each (prob ``her_ratio``) with a future achieved node.

        Each goal's transitions are the anchor's episode segment up to that goal (the HER
        transitions) plus ``uniform_per_goal`` uniform buffer transitions, or (``sweep``) every
        distinct move stored.

        Raises:
            GNNConfigError: the buffer is empty or an argument is out of range.
        """
        if len(self) == 0:
            raise GNNConfigError("the replay is empty; collect transitions before sampling")
        if n_goals < 1 or not 0.0 <= her_ratio <= 1.0 or uniform_per_goal < 0:
            raise GNNConfigError(f"bad sample args n_goals={n_goals}, her_ratio={her_ratio}, uniform_per_goal={uniform_per_goal}")
        lo, size, cap = self._oldest(), len(self), self.capacity
        swept = self.moves() if sweep else None
        goals: list[Any] = []
        nodes: list[Any] = []
        slots: list[Any] = []
        nxts: list[Any] = []
        reach: list[Any] = []
        n_rel = 0
        for _ in range(n_goals):
            t = lo + int(rng.integers(size))
            end = int(self.ep_end[t % cap])
            seg_end = end
            goal = int(self.goal[t % cap])
            if rng.random() < her_ratio:
                fut = (np.arange(t, min(end, t + max_segment))) % cap
                ok = fut[self.goal_pool[self.nxt[fut]]]
                if ok.size:
                    j = int(ok[rng.integers(ok.size)])
                    goal = int(self.nxt[j])
                    seg_end = t + int((j - t % cap) % cap) + 1
                    n_rel += 1
            seg = np.arange(t, min(seg_end, t + max_segment)) % cap
            reach.append(len(seg) if self.nxt[seg[-1]] == goal else 0)
            goals.append(goal)
            extra = swept if swept is not None else self._at((lo + rng.integers(size, size=uniform_per_goal)) % cap)
            for out, a, b in zip((nodes, slots, nxts), self._at(seg), extra, strict=True):
                out.append(np.concatenate([a, b]).astype(np.int64))
        return GoalBatch(np.asarray(goals, dtype=np.int64), nodes, slots, nxts, n_rel, reach)

    def state_dict(self) -> dict[str, Any]:
        keys = ("node", "slot", "nxt", "goal", "ep_end", "total", "goal_pool", "capacity", "move_next")
        return {k: getattr(self, k) for k in keys}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["capacity"]) != self.capacity:
            raise GNNConfigError(f"checkpoint replay capacity {state['capacity']} != configured {self.capacity}")
        for k in ("node", "slot", "nxt", "goal", "ep_end", "goal_pool"):
            setattr(self, k, np.asarray(state[k]).copy())
        self.total = int(state["total"])
        if "move_next" in state:
            self.move_next = np.asarray(state["move_next"]).copy()
        else:  # checkpoints from before the move table: rebuild it from the kept transitions
            live = np.arange(len(self))
            self.move_next[self.node[live], self.slot[live]] = self.nxt[live]


# ---------------------------------------------------------------------------------------------- policy
class QTablePolicy:
    """Greedy navigation from cached per-goal Q tables: ``policy(obs) -> move slot``.

    The goal is g*'s node (:func:`~precondrl.domains.astoria.bn.target_node`); the table for a
    goal is computed once (one GNN forward) and reused for the whole leg and later legs.

    Args:
        model: the trained :class:`GoalValueNet` (:class:`GoalGNN` or :class:`GoalVIN`).
        graph: the graph tensors.
        batch: goals per forward when precomputing.
        epsilon: probability of a uniformly random valid slot instead of the greedy one (0: greedy;
            0.05 is the classic DQN evaluation setting, which breaks deterministic cycles).
        seed: seed of the epsilon draws.

    Raises:
        GNNConfigError: ``epsilon`` outside [0, 1].
    """

    def __init__(
        self, model: GoalValueNet, graph: GraphTensors, *, batch: int = 32, epsilon: float = 0.0, seed: int | None = 0
    ) -> None:
        if not 0.0 <= float(epsilon) <= 1.0:
            raise GNNConfigError(f"epsilon must be in [0, 1], got {epsilon!r}")
        self.model, self.graph, self.batch = model, graph, int(batch)
        self.epsilon = float(epsilon)
        self.rng = np.random.default_rng(seed)
        self._tables: dict[int, np.ndarray] = {}

    def precompute(self, goals: Sequence[int]) -> None:
        """Compute the tables of many goals in batches."""
        todo = sorted({int(g) for g in goals if int(g) not in self._tables})
        with torch.no_grad():
            for i in range(0, len(todo), self.batch):
                chunk = todo[i : i + self.batch]
                q = self.model.q_values(self.graph, chunk).numpy()
                for g, t in zip(chunk, q, strict=True):
                    self._tables[g] = t

    def table(self, goal: int) -> np.ndarray:
        """``(N, D)`` Q table of one goal."""
        g = int(goal)
        if g not in self._tables:
            self.precompute([g])
        return self._tables[g]

    def clear(self) -> None:
        self._tables.clear()

    def cached(self) -> dict[int, np.ndarray]:
        """The tables computed since the last :meth:`clear` (a lagged actor: a checkpoint keeps them)."""
        return dict(self._tables)

    def restore(self, tables: dict[int, np.ndarray]) -> None:
        """Act from ``tables`` (from :meth:`cached`) until the next :meth:`clear`."""
        self._tables = {int(g): np.asarray(t) for g, t in tables.items()}

    def move(self, here: int, goal: int) -> int:
        """Slot from node ``here`` towards ``goal`` (greedy, or random with probability ``epsilon``)."""
        row = self.table(goal)[int(here)]
        if self.epsilon > 0.0 and self.rng.random() < self.epsilon:
            return int(self.rng.choice(np.flatnonzero(np.isfinite(row))))
        return int(np.argmax(row))

    def __call__(self, obs: np.ndarray) -> int:
        from precondrl.domains.astoria.bn import target_node

        o = np.asarray(obs)
        return self.move(int(o[0]), int(target_node(o)))


# ---------------------------------------------------------------------------------------------- trainer
GNNPlacement = Literal["se", "sv", "sl"]
"""Where the taxi's BN enters :class:`GNNHERTrainer` (see the module docstring)."""
GNNArch = Literal["mpnn", "vin", "metric"]
"""The goal-conditioned value net: :class:`GoalGNN`, :class:`GoalVIN` or :class:`~precondrl.agents.metric_gnn.GoalMetricGNN`."""
VinBackup = Literal["pyg", "gather"]
""":class:`GoalVIN`'s max-plus backup implementations (:data:`VIN_BACKUPS`)."""


@dataclass
class GNNHERConfig:
    """Hyper-parameters of :class:`GNNHERTrainer` (all saved to ``config.json``).

    Counts of "env steps" are summed over the ``n_envs`` lockstep envs; schedules keyed on them are
    checked after each lockstep round. Costs and rewards are in ``cost_unit`` metres.
    """

    placement: GNNPlacement = "se"
    """Where the BN enters: ``"se"`` two-leg trips through an Enforcer (g* picks each leg's goal), ``"sv"``
    BN-unaware training on single navigation legs of the raw env (the Verifier only at inference), ``"sl"``
    trips through an Observer with a learned head P_psi over (phi, sigma) combined with the navigation Q."""
    graph: str = "astoria"
    """Street network to train on: a bundled name (``"astoria"``, ``"astoria-zone7"``) or a path to an OSMnx
    ``.graphml`` file (``load_network``)."""
    seed: int = 0
    """Seeds the trainer's numpy generator (env seeds, exploration, replay sampling) and torch (initial weights)."""
    steps: int = 1_000_000
    """Training length in env steps, summed over the ``n_envs`` envs (>= 1); also the length the epsilon
    schedule's ``eps_fraction`` refers to."""
    hidden: int = 32
    """Width of the value net (>= 1): node states of ``mpnn`` and ``metric``, the move-cost MLP of ``vin``."""
    arch: GNNArch = "mpnn"
    """Value net: ``"mpnn"`` (:class:`GoalGNN`, recurrent message passing with a straight-line readout),
    ``"vin"`` (:class:`GoalVIN`, max-plus Bellman backups over learned move costs) or ``"metric"``
    (:class:`~precondrl.agents.metric_gnn.GoalMetricGNN`, a learned quasimetric between node embeddings)."""
    embed: int = 32
    """``arch="metric"`` only: dimensions of each half (asymmetric and symmetric) of the node embedding (>= 1)."""
    refine: int = 0
    """``arch="metric"`` only: goal-conditioned refinement rounds on top of the quasimetric (0: none,
    :class:`~precondrl.agents.metric_gnn.GoalMetricGNN`; > 0: :class:`~precondrl.agents.metric_gnn.GoalRefinedMetricGNN`)."""
    iterations: int = 24
    """Propagation steps per forward (>= 1): shared-layer applications of ``mpnn`` (its receptive field in
    hops), Bellman backups of ``vin`` (it stops earlier at the exact fixed point), message-passing rounds of
    ``metric``."""
    vin_backup: VinBackup = "pyg"
    """``arch="vin"`` only: ``"pyg"`` (a PyTorch Geometric ``MessagePassing`` layer over the edge list) or
    ``"gather"`` (one gather and max over the padded slot table: the same numbers, faster on CPU)."""
    grad_iterations: int = 0
    """``arch="mpnn"`` only: backpropagate through the last this many iterations, in 0..``iterations``
    (0: all); the early hops then cost a no-grad pass."""
    cost_unit: float = 100.0
    """Metres per unit of cost (> 0): the reward of a move is ``-edge_length / cost_unit``, and Q values,
    the Huber loss and ``huber_delta`` are in this unit."""
    lr: float = 1e-3
    """Adam learning rate of the value net (> 0)."""
    n_envs: int = 16
    """Envs stepped in lockstep in this process (>= 1); each acts from its goal's cached Q table."""
    horizon: int = 200
    """Env steps before an episode (a trip, or an SV leg) is truncated (>= 1)."""
    buffer_size: int = 1_000_000
    """Capacity of the HER replay in transitions (>= 1; the oldest are dropped first)."""
    learning_starts: int = 2_000
    """Transitions the replay must hold before TD updates start (>= 0; P_psi trains from its first label)."""
    train_every: int = 128
    """Env steps between training rounds (>= 1); a round runs ``updates_per_train`` TD steps (and, for SL,
    ``sl_updates_per_train`` P_psi steps)."""
    updates_per_train: int = 1
    """TD gradient steps per training round (>= 0)."""
    goals_per_batch: int = 8
    """Goals per TD gradient step (>= 1): each costs one online and one target forward over the graph."""
    uniform_per_goal: int = 256
    """Transitions drawn uniformly from the whole replay and added to each goal's HER segment (>= 0; valid
    because the reward depends on the goal only through termination); unused with ``sweep``."""
    her_ratio: float = 0.8
    """Probability in [0, 1] that a sampled anchor's goal is relabelled with a later achieved node of its
    episode (HER ``future``), restricted to the training endpoints."""
    return_bound: bool = True
    """Floor the TD target of a stretch that reached its goal at that stretch's observed return (moves are
    deterministic, so the return bounds ``Q*`` from below): long routes then teach in one update."""
    sweep: bool = False
    """Train each goal on every distinct move stored so far instead of ``uniform_per_goal`` random
    transitions (one forward values every node, so a full backup over the known moves is cheap)."""
    cost_loss: float = 0.0
    """``arch="vin"`` only: weight (>= 0) of a reward-model loss, the MSE of the learned move costs against the
    sampled moves' observed costs, added to the TD loss; 0 trains by the TD loss alone."""
    target_every: int = 50
    """TD gradient steps between hard syncs of the target network (>= 1)."""
    eps_start: float = 0.5
    """Epsilon-greedy exploration probability at step 0, in [0, 1]."""
    eps_end: float = 0.05
    """Exploration probability at the end of the schedule and after it, in [0, 1]."""
    eps_fraction: float = 0.3
    """Fraction in (0, 1] of ``steps`` over which epsilon falls linearly from ``eps_start`` to ``eps_end``."""
    table_refresh: int = 2_000
    """Env steps between refreshes of the acting Q tables (>= 1): the envs act from tables this stale (a
    lagged actor, one no-grad forward per goal)."""
    huber_delta: float = 1.0
    """Huber loss threshold of the TD loss, in cost units (> 0)."""
    grad_clip: float = 10.0
    """Maximum global gradient norm of a TD step (> 0)."""
    held_out_fraction: float = 0.2
    """Fraction in (0, 1) of the graph's nodes held out as evaluation endpoints, never training goals."""
    split_seed: int = 0
    """Seed of the train / held-out node split (independent of ``seed``, so seeds share one split)."""
    checkpoint_every: int = 50_000
    """Env steps between checkpoints written during training (>= 1; only with a run directory; the end of
    training always writes one)."""
    log_every: int = 10_000
    """Env steps between rows of ``metrics.jsonl`` (>= 1)."""
    sl_temperature: float = 1.0
    """``placement="sl"`` only: the navigation Q enters the joint argmax with P_psi as logits
    ``Q / sl_temperature`` (> 0; smaller trusts the Q values more)."""
    sl_lr: float = 3e-3
    """``placement="sl"`` only: Adam learning rate of the head P_psi (> 0)."""
    sl_updates_per_train: int = 4
    """``placement="sl"`` only: P_psi cross-entropy steps per training round (>= 0)."""
    sl_batch: int = 256
    """``placement="sl"`` only: minibatch size of a P_psi step (>= 1; capped by the labels stored)."""
    sl_buffer: int = 100_000
    """``placement="sl"`` only: capacity of P_psi's ring buffer of (features, BN label) pairs (>= 1)."""
    threads: int = 1
    """torch's intra-op thread count for this process (>= 1)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form JSON entries recorded in ``config.json`` (e.g. notes, tags); the trainer does not read them."""

    def validate(self) -> None:
        """Check the string options and ranges (:class:`GNNHERTrainer` calls it).

        Raises:
            GNNConfigError: an unknown ``placement``, ``arch`` or ``vin_backup`` (the message names the options),
                or an out-of-range value.
        """
        if self.placement not in get_args(GNNPlacement):
            raise GNNConfigError(f"placement must be 'se', 'sv' or 'sl', got {self.placement!r}")
        if self.arch not in get_args(GNNArch):
            raise GNNConfigError(f"arch must be 'mpnn' (GoalGNN), 'vin' (GoalVIN) or 'metric' (GoalMetricGNN), "
                                 f"got {self.arch!r}")
        if self.vin_backup not in get_args(VinBackup):
            raise GNNConfigError(f"vin_backup must be one of {get_args(VinBackup)}, got {self.vin_backup!r}")
        ints = ("steps", "hidden", "iterations", "n_envs", "horizon", "buffer_size", "train_every", "goals_per_batch", "target_every")
        for name in ints:
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise GNNConfigError(f"{name} must be a positive int, got {v!r}")
        if not 0.0 <= self.her_ratio <= 1.0:
            raise GNNConfigError(f"her_ratio must be in [0, 1], got {self.her_ratio!r}")
        if not (0.0 <= self.eps_end <= 1.0 and 0.0 <= self.eps_start <= 1.0 and 0.0 < self.eps_fraction <= 1.0):
            raise GNNConfigError("eps_start/eps_end must be in [0, 1] and eps_fraction in (0, 1]")
        if self.lr <= 0 or self.cost_unit <= 0:
            raise GNNConfigError("lr and cost_unit must be > 0")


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
        from precondrl.domains.astoria import load_network, make_bn, split_nodes, train_trip_sampler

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
        self.p_head: nn.Module | None = None
        if c.placement == "sl":
            from precondrl.placements.learner import make_p_head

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
            cfg_path = self.run_dir / CONFIG
            ck = self.run_dir / CHECKPOINT
            if resume and ck.exists():
                self._load(ck)
            else:
                cfg_path.write_text(json.dumps(asdict(c), indent=2, sort_keys=True))

    def _make_model(self) -> GoalValueNet:
        c = self.config
        if c.arch == "vin":
            return GoalVIN(c.hidden, c.iterations, backup=c.vin_backup)
        if c.arch == "metric":
            from precondrl.agents.metric_gnn import GoalMetricGNN, GoalRefinedMetricGNN

            if c.refine:
                return GoalRefinedMetricGNN(c.hidden, c.iterations, c.embed, c.refine)
            return GoalMetricGNN(c.hidden, c.iterations, c.embed)
        return GoalGNN(c.hidden, c.iterations, c.grad_iterations)

    # ------------------------------------------------------------------ envs
    def _make_envs(self) -> list[Any]:
        from precondrl.domains.astoria import make_env

        c = self.config
        kind: Any = {"se": "se", "sv": "raw", "sl": "sl"}[c.placement]  # SV trains BN-unaware on the raw env
        seeds = self.rng.integers(2**31 - 1, size=c.n_envs)
        return [make_env(kind, graph=self.network, trips=self.sampler, horizon=c.horizon, seed=int(s)) for s in seeds]

    def epsilon(self) -> float:
        c = self.config
        frac = min(1.0, self.env_steps / max(1.0, c.eps_fraction * c.steps))
        return c.eps_start + frac * (c.eps_end - c.eps_start)

    # ------------------------------------------------------------------ learning
    def _td_update(self) -> float:
        c = self.config
        batch = self.replay.sample(self.rng, c.goals_per_batch, her_ratio=c.her_ratio, uniform_per_goal=c.uniform_per_goal,
                                   sweep=c.sweep)
        goals = torch.as_tensor(batch.goals)
        c_hat: torch.Tensor | None = None
        if isinstance(self.model, GoalVIN) and isinstance(self.target, GoalVIN):  # one planning loop for both nets
            c_hat, c_t = self.model.move_costs(self.graph), self.target.move_costs(self.graph)
            v, v_t = vin_values(self.graph, goals, [self.model, self.target], [c_hat, c_t])
            q = self.model.q_values(self.graph, goals, values=v, c_hat=c_hat)
            q_t = self.target.q_values(self.graph, goals, values=v_t, c_hat=c_t).detach()
        else:
            q = self.model.q_values(self.graph, goals)
            with torch.no_grad():
                q_t = self.target.q_values(self.graph, goals)
        with torch.no_grad():
            a_star = q.detach().argmax(dim=-1)  # double DQN: online argmax, target value
            v_next = q_t.gather(-1, a_star[..., None]).squeeze(-1)  # (B, N)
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
            pred = q[i, n, k]
            losses.append(nn.functional.huber_loss(pred, target, delta=c.huber_delta, reduction="mean"))
        if not losses:
            return float("nan")
        loss = torch.stack(losses).mean()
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
        from precondrl.placements.learner import joint_logits, joint_to_env_action

        assert self.p_head is not None
        d = self.network.max_degree
        nav = torch.as_tensor(np.where(np.isfinite(nav_slot_q), nav_slot_q / self.config.sl_temperature, -1e9), dtype=torch.float32)
        feat = torch.as_tensor(np.asarray(obs["precond"][: self.p_dim], dtype=np.float32))
        with torch.no_grad():
            j = int(joint_logits(nav[:d], self.p_head(feat)).argmax())
        return joint_to_env_action(self.bn, j)

    # ------------------------------------------------------------------ collection
    def train(self, steps: int | None = None, *, callback: Callable[[GNNHERTrainer], None] | None = None) -> GNNHERTrainer:
        """Collect and learn until ``env_steps >= steps`` (default ``config.steps``); resumable."""
        from precondrl.domains.astoria.bn import target_node
        from precondrl.placements.learner import SLLabeler

        c = self.config
        total = c.steps if steps is None else int(steps)
        if total < 1:
            raise GNNConfigError(f"steps must be >= 1, got {steps!r}")
        if self.run_dir is not None:  # rows a killed run logged after its checkpoint are trained again
            truncate_metrics(self.run_dir / METRICS, self.env_steps, key="env_steps")
        labeler = SLLabeler(self.bn) if c.placement == "sl" else None
        nav_only = c.placement == "sv"
        loop = self._loop if self._loop is not None and self._loop["env_steps"] == self.env_steps else None
        restored = load_state(loop["envs"], "the training envs") if loop is not None else None
        if loop is not None and restored is not None:  # resumed inside a train(): go on exactly where it was
            envs, obs, stage = restored["envs"], restored["obs"], restored["stage"]
            next_train, next_refresh, next_log = loop["next_train"], loop["next_refresh"], loop["next_log"]
            same = loop["checkpoint_every"] == c.checkpoint_every  # a resume may change only when it writes
            next_ck = loop["next_ck"] if same else self.env_steps + c.checkpoint_every
            losses: list[float] = list(loop["losses"])
            self.policy.restore(loop["tables"])
        else:
            envs = self._make_envs()
            obs = [e.reset()[0] for e in envs]
            stage = [[[], [], [], []] for _ in envs]
            next_train = self.env_steps + c.train_every
            next_refresh = self.env_steps + c.table_refresh
            next_ck = self.env_steps + c.checkpoint_every
            next_log = self.env_steps + c.log_every
            losses = []
        self._loop = None
        t0 = time.time()
        while self.env_steps < total:
            eps = self.epsilon()
            raw = [ob["obs"] if isinstance(ob, dict) else ob for ob in obs]
            goals = [int(o[1]) if nav_only else int(target_node(o)) for o in raw]
            self.policy.precompute(goals)  # one batched forward for this round's new goals
            for i, env in enumerate(envs):
                ob, goal = obs[i], goals[i]
                here = int(raw[i][0])
                tab = self.policy.table(goal)[here]
                deg = int(self.network.degree[here])
                slot = int(self.rng.integers(deg)) if self.rng.random() < eps else int(np.argmax(tab))
                action = slot
                if labeler is not None:
                    ev = env.get_wrapper_attr("evaluation")
                    j = self.p_n % c.sl_buffer
                    self.p_x[j] = ob["precond"][: self.p_dim]
                    self.p_y[j] = labeler(ev)
                    self.p_n += 1
                    action = self.sl_action(ob, tab) if self.rng.random() >= eps else slot
                    if self.rng.random() < eps * 0.1:  # rare structural exploration
                        action = int(self.rng.choice([self.bn.structural[0].action, self.bn.structural[1].action]))
                ob2, _, term, trunc, info = env.step(action)
                self.env_steps += 1
                o2 = ob2["obs"] if isinstance(ob2, dict) else ob2
                there = int(o2[0])
                if there != here and action < self.network.max_degree and here != goal:
                    for lst, val in zip(stage[i], (here, action, there, goal), strict=True):
                        lst.append(val)
                reached_leg = nav_only and there == goal
                if term or trunc or reached_leg:
                    self.replay.add_episode(*stage[i])
                    stage[i] = [[], [], [], []]
                    self.episodes += 1
                    self.successes.append(float(bool(info.get("success", False)) or reached_leg))
                    ob2, _ = env.reset()
                obs[i] = ob2
            if self.env_steps >= next_refresh:
                self.policy.clear()
                next_refresh += c.table_refresh
            if self.env_steps >= next_train:
                next_train += c.train_every
                if self.p_head is not None and self.p_n > 0:  # P_psi learns from the first labels on
                    for _ in range(c.sl_updates_per_train):
                        self._sl_update()
                if len(self.replay) >= c.learning_starts:
                    for _ in range(c.updates_per_train):
                        losses.append(self._td_update())
                    # acting tables are refreshed every table_refresh steps (a lagged actor, as in DQN)
            if self.env_steps >= next_log:
                next_log += c.log_every
                self._log(losses, time.time() - t0)
                losses = []
            if self.env_steps >= next_ck and self.run_dir is not None:
                next_ck += c.checkpoint_every
                self.wall_s += time.time() - t0
                t0 = time.time()
                self._loop = {"env_steps": self.env_steps, "next_train": next_train, "next_refresh": next_refresh,
                              "next_log": next_log, "next_ck": next_ck, "checkpoint_every": c.checkpoint_every,
                              "losses": list(losses), "tables": self.policy.cached(),
                              "envs": dump_state({"envs": envs, "obs": obs, "stage": stage}, "the training envs")}
                self.save()
                self._loop = None
            if callback is not None:
                callback(self)
        for i in range(len(envs)):  # unfinished episodes still teach navigation
            self.replay.add_episode(*stage[i])
        self._loop = None  # the final checkpoint ends the loop: a later train() starts a new one
        self.wall_s += time.time() - t0
        self.policy.clear()
        if self.run_dir is not None:
            self.save()
        return self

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
                f.write(json.dumps(row) + "\n")

    # ------------------------------------------------------------------ checkpoint
    def state_dict(self) -> dict[str, Any]:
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
        """Write the checkpoint atomically (default ``run_dir/checkpoint.pt``)."""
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
