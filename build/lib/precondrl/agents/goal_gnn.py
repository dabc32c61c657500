"""Goal-conditioned value nets over a street graph: the interface and the message-passing GNN.

One forward pass of a :class:`GoalValueNet` for a goal node ``g`` yields ``V(n | g)`` for *every*
node ``n``, and from it ``Q(n, k | g)`` for every out-edge slot ``k``, so acting is a table lookup
for a whole leg and a training minibatch computes each goal's values once.

:class:`GoalGNN` (``arch="mpnn"``) is a recurrent, shared-weight message-passing net over the
reversed street graph:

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
  straight-line term of the readout covers what lies beyond it). ``grad_iterations`` truncates
  backpropagation to the last iterations, so a deep receptive field costs mostly no-grad passes.
* **Readout** (afterstate form): ``V(m | g) = -d_line(m, g) - softplus(MLP(h_m))`` (the true
  remaining distance is never below the straight line), ``V(g | g) = 0`` (terminal), and
  ``Q(n, k | g) = -c(n, k) + V(nbr(n, k) | g)`` with ``c`` the edge length in ``cost_unit`` metres;
  invalid slots are ``-inf``.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors

__all__ = ["GoalGNN", "GoalValueNet"]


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
    """Goal-conditioned recurrent message-passing value network (see the module docstring).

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

