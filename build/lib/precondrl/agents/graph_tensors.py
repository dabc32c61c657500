"""A street graph compiled to dense torch tables for the goal-conditioned value nets.

:class:`GraphTensors` holds what every net in this package reads (geometry only; nothing encodes a
route): the padded out-neighbour table and its mask, move costs in ``cost_unit`` metres, static node
features, planar positions and move headings, plus the value-flow edge list a PyTorch Geometric
layer propagates along. :class:`GNNConfigError` is the typed error of the graph agents.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from precondrl.core.errors import PrecondError

__all__ = ["GNNConfigError", "GraphTensors"]


class GNNConfigError(PrecondError, ValueError):
    """A bad configuration value or input to the GNN agent (the message names it and the fix)."""



class GraphTensors:
    """A street network compiled to dense torch tables.

    The network is anything with ``neighbors`` (``(N, D)``, -1 padded), ``lengths``, ``x`` and ``y``
    (e.g. :class:`~precondrl.domains.astoria.StreetNetwork`).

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
        self._laplacian_pe: dict[int, torch.Tensor] = {}

    def laplacian_pe(self, k: int) -> torch.Tensor:
        """``(N, k)`` Laplacian positional encodings: the graph's ``k`` smoothest non-trivial eigenvectors.

        Eigenvectors 1..k (by eigenvalue) of the symmetric normalised Laplacian
        ``I - D^-1/2 A D^-1/2`` of the undirected street graph (a street between two nodes in either
        direction is one edge), scaled by ``sqrt(N)`` so their entries are O(1). Each eigenvector's sign
        is fixed so that its largest-magnitude entry is positive. They encode where a node sits in the
        graph's connectivity (which side of a bridge or a barrier), not a route, a hop count or a
        distance to any goal. Computed once per ``k`` (a dense eigendecomposition: a few hundred ms for
        a graph of a thousand nodes).

        Raises:
            GNNConfigError: ``k`` < 1 or >= the number of nodes.
        """
        k = int(k)
        if not 1 <= k < self.n_nodes:
            raise GNNConfigError(f"laplacian_pe: k must be in 1..{self.n_nodes - 1} for this graph, got {k}")
        cached = self._laplacian_pe.get(k)
        if cached is None:
            n = self.n_nodes
            adj = np.zeros((n, n))
            src, dst = self.move_src.numpy(), self.nbr[self.move_src, self.move_slot].numpy()
            adj[src, dst] = adj[dst, src] = 1.0
            np.fill_diagonal(adj, 0.0)
            deg = adj.sum(1)
            inv = np.where(deg > 0, 1.0 / np.sqrt(np.maximum(deg, 1e-12)), 0.0)
            lap = np.eye(n) - inv[:, None] * adj * inv[None, :]
            _, vec = np.linalg.eigh(lap)
            pe = vec[:, 1 : k + 1] * math.sqrt(n)
            sign = np.sign(pe[np.abs(pe).argmax(axis=0), np.arange(k)])
            cached = self._laplacian_pe[k] = torch.as_tensor(pe * np.where(sign == 0, 1.0, sign), dtype=torch.float32)
        return cached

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

