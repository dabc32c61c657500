"""A message-passing GNN whose goal-conditioned values are a learned quasimetric between node embeddings.

:class:`GoalMetricGNN` (``arch="metric"``) is the taxi's learned GNN policy:

* **Inputs** (listed in :data:`INPUTS`; geometry and degrees only): per node its normalised
  planar position, in/out degree and mean out-edge length, and optionally (``lap_pe=k``) the
  graph's ``k`` smoothest Laplacian eigenvectors (:meth:`GraphTensors.laplacian_pe`); per move its
  length and heading. Nothing encodes a route, a hop count or a distance to a goal, and nothing
  depends on the goal.
* **Message passing** (weight-tied rounds, gated update): ``h_0 = MLP(node features)``; each of
  ``iterations`` rounds sends ``m(n <- u) = MLP([h_u, h_n, e_nu])`` along every move, in both
  directions (from out-neighbours and from in-neighbours, two message functions), aggregates each
  direction by max and mean, and updates ``h_n <- GRU(agg_n, h_n)``.
* **Readout**: an embedding ``phi(n) = (a(n), s(n))`` and a quasimetric over embeddings (a
  metric residual network, Liu et al. 2022):
  ``d(n, g) = scale * (max_i relu(a_i(n) - a_i(g)) + ||s(n) - s(g)||)``, so ``d(g, g) = 0`` and
  ``d`` obeys the triangle inequality without being symmetric (one-way streets). ``s(n)`` adds a
  learned linear map of the node's position, initialised (with the GNN's output layer at zero) so that
  the untrained ``d`` is the straight-line distance: greedy moves on it are the memoryless geometric
  walker, which gets stuck on most trips (``vin_untrained``'s counterpart; a test pins it). The values are
  ``V(n | g) = -d(n, g)``, and ``Q(n, k | g) = -c(n, k) + V(nbr(n, k) | g)`` (the afterstate form of
  :class:`~precondrl.agents.goal_gnn.GoalValueNet`: ``c`` is the move's own reward, the env's, never a
  sum over a route).

What is learned is the embedding (and through it the values), by TD with HER alone: there is no
Bellman backup, fixed point or planner inside the network, and no loss on the edge lengths. The
embeddings do not depend on the goal, so one forward over the graph values every (node, goal)
pair: a goal's value map is a comparison of embeddings, not a search.
"""

from __future__ import annotations

from typing import Any, cast

import torch
from torch import nn

from precondrl.agents.goal_gnn import GoalValueNet
from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors

__all__ = ["INPUTS", "GoalMetricGNN", "GoalRefinedMetricGNN"]

INPUTS = {
    "node": ("x_norm", "y_norm", "out_degree", "in_degree", "mean_out_length"),
    "positional": ("laplacian_eigenvectors",),
    "edge": ("length", "heading_x", "heading_y"),
}
"""Every input :class:`GoalMetricGNN` reads (``GraphTensors.static`` columns, the ``lap_pe`` Laplacian
eigenvectors when asked for, then per move); tests pin it."""


class _Reverse:
    """The in-neighbour table of a graph: ``(N, R)`` sources of the moves into each node, padded."""

    def __init__(self, graph: GraphTensors) -> None:
        src, slot = graph.move_src, graph.move_slot
        dst = graph.nbr[src, slot]
        n = graph.n_nodes
        indeg = torch.bincount(dst, minlength=n)
        r = int(indeg.max()) if indeg.numel() else 1
        order = torch.argsort(dst, stable=True)
        dst_sorted = dst[order]
        start = torch.cumsum(indeg, 0) - indeg
        rank = torch.arange(dst.numel()) - start[dst_sorted]
        self.src = torch.arange(n)[:, None].repeat(1, r)  # padded with the node itself
        self.slot = torch.zeros(n, r, dtype=torch.long)
        self.mask = torch.zeros(n, r, dtype=torch.bool)
        self.src[dst_sorted, rank] = src[order]
        self.slot[dst_sorted, rank] = slot[order]
        self.mask[dst_sorted, rank] = True


class GoalMetricGNN(GoalValueNet):
    """Goal-independent message passing and a quasimetric readout (see the module docstring).

    Args:
        hidden: width of the node states.
        iterations: weight-tied message-passing rounds.
        embed: dimensions of each half of the embedding (asymmetric ``a`` and symmetric ``s``).
        lap_pe: Laplacian eigenvectors added to each node's inputs (0: none).
        move_head: width of a per-move correction (0: none): ``Q(n, k | g) = -c(n, k) + V(m | g) +
            A(n, k | g)``, ``A`` an MLP of one move's embedding differences to the goal (``phi(n) - phi(g)``,
            ``phi(m) - phi(g)``), its features and its one-move residual ``-c + V(m) - V(n)``; zero at
            initialisation, so the untrained net is the plain quasimetric's. One layer per (node, move,
            goal): no message passing per goal, no route summed.

    Raises:
        GNNConfigError: a size < 1, or ``lap_pe`` or ``move_head`` < 0.

    Example:
        >>> from precondrl.domains.astoria import load_network  # doctest: +SKIP
        >>> g = GraphTensors(load_network("astoria-zone7"))  # doctest: +SKIP
        >>> GoalMetricGNN().node_values(g, [0, 5]).shape  # doctest: +SKIP
        torch.Size([2, 179])
    """

    def __init__(self, hidden: int = 64, iterations: int = 8, embed: int = 32, lap_pe: int = 0,
                 move_head: int = 0) -> None:
        super().__init__()
        if min(int(hidden), int(iterations), int(embed)) < 1:
            raise GNNConfigError(f"hidden, iterations and embed must be >= 1, got {hidden!r}, {iterations!r}, {embed!r}")
        if int(lap_pe) < 0 or int(move_head) < 0:
            raise GNNConfigError(f"lap_pe and move_head must be >= 0 (0: none), got {lap_pe!r}, {move_head!r}")
        self.hidden, self.iterations, self.embed, self.lap_pe = int(hidden), int(iterations), int(embed), int(lap_pe)
        h = self.hidden
        n_node, n_edge = len(INPUTS["node"]) + self.lap_pe, len(INPUTS["edge"])
        self.enc = nn.Sequential(nn.Linear(n_node, h), nn.ReLU(), nn.Linear(h, h))
        self.nodes_lin = nn.Linear(h, 4 * h)  # [A_out h_u | B_out h_n | A_in h_u | B_in h_n] in one matmul
        self.edge_out = nn.Linear(n_edge, h)
        self.edge_in = nn.Linear(n_edge, h)
        self.agg = nn.Linear(4 * h, h)
        self.gru = nn.GRUCell(h, h)
        last = nn.Linear(h, 2 * self.embed)
        nn.init.zeros_(last.weight)  # the embedding starts at the position term below
        nn.init.zeros_(last.bias)
        self.out = nn.Sequential(nn.Linear(h, h), nn.ReLU(), last)
        # a learned linear map of the node's position into the symmetric half, initialised so that the
        # untrained d is the straight-line distance (a positional encoding, not a distance input)
        self.pos = nn.Linear(2, self.embed, bias=False)
        with torch.no_grad():
            self.pos.weight.zero_()
            self.pos.weight[0, 0] = self.pos.weight[1, 1] = 1.0
        self.move_head = int(move_head)
        if self.move_head:
            head_last = nn.Linear(self.move_head, 1)
            nn.init.zeros_(head_last.weight)  # the correction starts at zero
            nn.init.zeros_(head_last.bias)
            self.head = nn.Sequential(nn.Linear(4 * self.embed + n_edge + 1, self.move_head), nn.ReLU(), head_last)
        self.forward_count = 0
        self._reverse: dict[int, _Reverse] = {}
        self._states: dict[int, tuple[int, torch.Tensor]] = {}  # per graph: (weights version, node states)

    # -- embedding
    def _edge_features(self, graph: GraphTensors) -> torch.Tensor:
        """``(N, D, 3)`` per move: length (cost units) and heading."""
        return torch.cat([graph.cost[..., None], graph.heading], dim=-1)

    @staticmethod
    def _aggregate(a_other: torch.Tensor, b_self: torch.Tensor, other: torch.Tensor, e: torch.Tensor,
                   mask: torch.Tensor) -> torch.Tensor:
        """Max and mean of the messages ``relu(A h_u + B h_n + E e_nu)`` over the valid slots of each node.

        ``e`` is already ``E e_nu`` with padded slots at a large negative bias, so their messages are 0:
        neutral for the max (messages are >= 0) and left out of the mean by the count.
        """
        # index_select, not a[other]: its backward is an index_add (advanced indexing's is a slow index_put)
        gathered = a_other.index_select(0, other.reshape(-1)).view(*other.shape, -1)
        m = torch.relu(gathered + b_self[:, None, :] + e)
        deg = mask.sum(dim=1, keepdim=True).clamp(min=1)
        return torch.cat([m.amax(dim=1), m.sum(dim=1) / deg], dim=-1)

    def embeddings(self, graph: GraphTensors) -> tuple[torch.Tensor, torch.Tensor]:
        """``(a, s)``, each ``(N, embed)``: the asymmetric and symmetric halves of every node's embedding."""
        return self._readout(graph, self._node_states(graph))

    def _node_states(self, graph: GraphTensors) -> torch.Tensor:
        """``(N, hidden)`` node states after the goal-independent message passing.

        Without gradients (acting, or a target net that requires none) they are computed once per graph
        and weights: the cache is keyed on the parameters' version counters, which every in-place
        update (an optimiser step, ``load_state_dict``) advances.
        """
        if torch.is_grad_enabled() and any(p.requires_grad for p in self.parameters()):
            return self._message_passing(graph)
        version = sum(p._version for p in self.parameters())
        hit = self._states.get(id(graph))
        if hit is None or hit[0] != version:
            hit = self._states[id(graph)] = (version, self._message_passing(graph))
        return hit[1]

    def _message_passing(self, graph: GraphTensors) -> torch.Tensor:
        rev = self._reverse.get(id(graph))
        if rev is None:
            rev = self._reverse[id(graph)] = _Reverse(graph)
        feat = self._edge_features(graph)
        e_out = self.edge_out(feat) + (~graph.mask)[..., None].float() * -1e4
        e_in = self.edge_in(feat[rev.src, rev.slot]) + (~rev.mask)[..., None].float() * -1e4
        h = self.enc(graph.static if not self.lap_pe else torch.cat([graph.static, graph.laplacian_pe(self.lap_pe)], dim=1))
        hd = self.hidden
        for _ in range(self.iterations):
            ab = self.nodes_lin(h)
            agg = torch.cat([self._aggregate(ab[:, :hd], ab[:, hd : 2 * hd], graph.nbr, e_out, graph.mask),
                             self._aggregate(ab[:, 2 * hd : 3 * hd], ab[:, 3 * hd :], rev.src, e_in, rev.mask)], dim=-1)
            h = self.gru(torch.relu(self.agg(agg)), h)
        return h

    def _readout(self, graph: GraphTensors, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The embedding halves ``(a, s)`` of node states ``h``."""
        phi = self.out(h)
        return phi[:, : self.embed], phi[:, self.embed :] + self.pos(graph.static[:, :2])

    # -- values
    def node_values(self, graph: GraphTensors, goals: Any) -> torch.Tensor:
        """``(B, N)`` ``V(n | g) = -d(n, g)`` in cost units (exactly 0 at the goal)."""
        g = graph.check_goals(goals)
        self.forward_count += g.numel()
        return self._metric_values(graph, g, self._node_states(graph))

    def q_values(self, graph: GraphTensors, goals: Any, values: torch.Tensor | None = None) -> torch.Tensor:
        """``(B, N, D)`` Q of every move; invalid slots ``-inf``.

        With ``move_head``, the afterstate form plus the per-move correction; given ``values`` (precomputed
        ``V``), the afterstate form of those values alone.
        """
        if not self.move_head or values is not None:
            return super().q_values(graph, goals, values)
        g = graph.check_goals(goals)
        self.forward_count += g.numel()
        a, s = self._readout(graph, self._node_states(graph))
        v = self._quasimetric(graph, g, a, s)  # (B, N)
        scale = graph.span_km / graph.km_per_unit
        q0 = -graph.cost[None] + v[:, graph.nbr]  # (B, N, D)
        residual = ((q0 - v[..., None]) / scale).clamp(-1.0, 1.0)[..., None]  # one move: -c + V(m) - V(n)
        # the head's first layer on [phi(n) - phi(g), phi(m) - phi(g), move features, residual], split by part
        # (a linear map of a difference is the difference of the maps: no (B, N, D, 4E) tensor is built)
        first, last = cast(nn.Linear, self.head[0]), cast(nn.Linear, self.head[2])
        e2 = 2 * self.embed
        w_n, w_m, w_e, w_r = first.weight.split([e2, e2, len(INPUTS["edge"]), 1], dim=1)
        phi = torch.cat([a, s], dim=1)  # (N, 2E)
        p_n, p_m = phi @ w_n.T, phi @ w_m.T  # (N, H)
        at_move = p_n[:, None] + p_m[graph.nbr] + self._edge_features(graph) @ w_e.T + first.bias  # (N, D, H)
        hidden = torch.relu(at_move[None] - (p_n + p_m)[g][:, None, None] + residual * w_r[:, 0])
        q = q0 + last(hidden).squeeze(-1)
        return q.masked_fill(~graph.mask[None], float("-inf"))

    def _metric_values(self, graph: GraphTensors, g: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        """``-d(n, g)`` from the node states ``h`` (0 at each goal)."""
        a, s = self._readout(graph, h)
        return self._quasimetric(graph, g, a, s)

    @staticmethod
    def _quasimetric(graph: GraphTensors, g: torch.Tensor, a: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """``-d(n, g)`` from the embedding halves (0 at each goal)."""
        asym = torch.relu(a[None, :, :] - a[g][:, None, :]).amax(dim=-1)
        diff = s[None, :, :] - s[g][:, None, :]
        sym = torch.sqrt((diff * diff).sum(dim=-1) + 1e-8) - 1e-4  # smooth at 0, exactly 0 at n = g
        scale = graph.span_km / graph.km_per_unit  # embedding units ~ the graph's span
        at_goal = torch.zeros(g.numel(), graph.n_nodes, dtype=torch.bool)
        at_goal[torch.arange(g.numel()), g] = True
        return (-(scale * (asym + sym))).masked_fill(at_goal, 0.0)


class GoalRefinedMetricGNN(GoalMetricGNN):
    """:class:`GoalMetricGNN`'s quasimetric, refined per goal by goal-conditioned message passing.

    A global embedding cannot place every node to within the length of one move, and a greedy move on
    values that err by more than that can cycle. Here each goal's values ``V_0 = -d`` seed a second,
    goal-conditioned message passing over the street graph (``refine`` weight-tied rounds, messages
    from each node's out-neighbours along its moves, max and mean aggregation, a residual update with
    LayerNorm) whose readout corrects them: ``V(n | g) = V_0(n | g) - r(z_n)``, ``V(g | g) = 0``. Its
    inputs per node are ``V_0`` (scaled), a goal indicator and the goal-independent node state; per
    move the move's features and the base values' one-move residual ``-c(n, k) + V_0(m) - V_0(n)``
    (the afterstate form of ``V_0``, one move: no route is summed). The correction starts at zero, so
    the untrained net is :class:`GoalMetricGNN`'s.

    Args:
        hidden, iterations, embed: as :class:`GoalMetricGNN`.
        refine: goal-conditioned rounds (the refinement's reach in moves).
        lap_pe: as :class:`GoalMetricGNN`.

    Raises:
        GNNConfigError: a size < 1, or ``lap_pe`` < 0.
    """

    def __init__(self, hidden: int = 32, iterations: int = 6, embed: int = 16, refine: int = 8, lap_pe: int = 0) -> None:
        super().__init__(hidden, iterations, embed, lap_pe)
        if int(refine) < 1:
            raise GNNConfigError(f"refine must be >= 1, got {refine!r}")
        self.refine = int(refine)
        h = self.hidden
        self.z_enc = nn.Linear(2, h)
        self.z_h = nn.Linear(h, h, bias=False)
        self.z_nodes = nn.Linear(h, 2 * h)  # [A z_m | C z_n] in one matmul
        self.z_edge = nn.Linear(len(INPUTS["edge"]) + 1, h)
        self.z_upd = nn.Sequential(nn.Linear(3 * h, h), nn.ReLU(), nn.Linear(h, h))
        self.z_norm = nn.LayerNorm(h)
        self.z_out = nn.Linear(h, 1)
        nn.init.zeros_(self.z_out.weight)
        nn.init.zeros_(self.z_out.bias)

    def node_values(self, graph: GraphTensors, goals: Any) -> torch.Tensor:
        """``(B, N)`` refined values in cost units (exactly 0 at the goal)."""
        g = graph.check_goals(goals)
        self.forward_count += g.numel()
        v0, at_goal, z, e, deg = self._refine_start(graph, g)
        for _ in range(self.refine):
            z = self._refine_round(graph, z, e, deg)
        v = v0 - self.z_out(z).squeeze(-1)
        return v.masked_fill(at_goal, 0.0)

    def _refine_start(self, graph: GraphTensors, g: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The base values ``v0`` (B, N), the goal indicator, the initial states ``z`` and the rounds' move terms."""
        h_nodes = self._node_states(graph)
        v0 = self._metric_values(graph, g, h_nodes)  # (B, N)
        b, n = g.numel(), graph.n_nodes
        scale = graph.span_km / graph.km_per_unit
        at_goal = torch.zeros(b, n)
        at_goal[torch.arange(b), g] = 1.0
        z = torch.relu(self.z_enc(torch.stack([v0 / scale, at_goal], dim=-1)) + self.z_h(h_nodes)[None])
        residual = (-graph.cost[None] + v0[:, graph.nbr] - v0[..., None]).clamp(-5.0, 5.0)  # (B, N, D)
        feat = torch.cat([self._edge_features(graph)[None].expand(b, -1, -1, -1), residual[..., None]], dim=-1)
        e = self.z_edge(feat) + (~graph.mask)[None, ..., None].float() * -1e4
        deg = graph.mask.sum(dim=1).clamp(min=1)[None, :, None].float()
        return v0, at_goal.bool(), z, e, deg

    def _refine_round(self, graph: GraphTensors, z: torch.Tensor, e: torch.Tensor, deg: torch.Tensor) -> torch.Tensor:
        """One goal-conditioned round: messages from each node's out-neighbours, max and mean, residual update."""
        b, n, h = z.shape
        ac = self.z_nodes(z)
        near = ac[..., :h].index_select(1, graph.nbr.reshape(-1)).view(b, n, -1, h)  # (B, N, D, H): each move's end node
        m = torch.relu(near + ac[..., None, h:] + e)
        return self.z_norm(z + self.z_upd(torch.cat([z, m.amax(dim=2), m.sum(dim=2) / deg], dim=-1)))
