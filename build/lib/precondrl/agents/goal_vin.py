"""A value-iteration graph network (GVIN) with its fixed-point gradient.

:class:`GoalVIN` (``arch="vin"``) has the inputs of :class:`~precondrl.agents.goal_gnn.GoalGNN`, but
its propagation is a built-in max-plus Bellman backup over a learned move-cost model, so what it
learns is the cost of a move, not the routing algorithm. The backup is a PyTorch Geometric
``MessagePassing`` layer (or the same backup as a gather over the slot table); at the exact fixed
point the gradient is taken directly by :class:`_FixedPointRoutes` (each node's gradient pushed down
its shortest-route tree) instead of through every backup. :func:`vin_values` plans several nets'
value maps (an online and a target net) in one batched loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import torch
from torch import nn

from precondrl.agents.goal_gnn import GoalValueNet
from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors

__all__ = ["VIN_BACKUPS", "GoalVIN", "VinBackup", "vin_values"]

VinBackup = Literal["pyg", "gather"]
""":class:`GoalVIN`'s max-plus backup implementations (:data:`VIN_BACKUPS`)."""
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
        """Up to ``iterations`` backups from ``v`` (N, C) under per-channel costs ``c_hat`` (N, D, C).

        Returns:
            The values and ``True`` if they reached the exact fixed point.
        """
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
        """``(B, N, D)`` ``Q(n, k | g) = -c_hat(n, k) + V(nbr(n, k) | g)`` under the net's own cost model.

        Acting greedily then follows the route its value map was planned on (the TD target still
        uses the real reward).
        """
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
