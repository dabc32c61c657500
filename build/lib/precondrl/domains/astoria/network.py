"""A validated street graph compiled to numpy tables: :class:`StreetNetwork`, and :func:`load_network`.

One action slot per distinct out-neighbour (ascending node index), move lengths, coordinates,
straight-line distances and cached Dijkstra distances; re-exported by
:mod:`precondrl.domains.astoria.data`.
"""

from __future__ import annotations

import difflib
import os
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from precondrl.domains.astoria.graphs import GraphError, UnknownNodeError, load_graph, validate_graph

if TYPE_CHECKING:  # pragma: no cover
    import networkx as nx

    from precondrl.domains.astoria.trips import Trip

__all__ = ["EARTH_RADIUS_M", "StreetNetwork", "load_network"]

EARTH_RADIUS_M = 6_371_008.8


def _sort_key(nodes: Iterable[Hashable]) -> list[Hashable]:
    nodes = list(nodes)
    try:
        return sorted(nodes)  # type: ignore[type-var]
    except TypeError:
        return sorted(nodes, key=repr)


@dataclass(eq=False)
class StreetNetwork:
    """A validated street graph compiled to numpy tables for fast stepping.

    Attributes:
        graph: the validated ``MultiDiGraph``.
        nodes: node ids in the fixed order (index ``i`` is ``nodes[i]``).
        neighbors: ``(n_nodes, max_degree)`` int64; ``neighbors[i, k]`` is the index of the ``k``-th
            distinct out-neighbour of node ``i`` (ascending index), ``-1`` past its out-degree.
        lengths: ``(n_nodes, max_degree)`` float64 metres of those moves (shortest parallel edge), ``nan`` past it.
        degree: ``(n_nodes,)`` distinct out-degree.
        x, y: node coordinates (lon/lat when ``geographic``).
        geographic: coordinates are lon/lat degrees (EPSG:4326); else planar metres.
    """

    graph: nx.MultiDiGraph
    nodes: tuple[Hashable, ...] = field(init=False)
    neighbors: np.ndarray = field(init=False, repr=False)
    lengths: np.ndarray = field(init=False, repr=False)
    degree: np.ndarray = field(init=False, repr=False)
    x: np.ndarray = field(init=False, repr=False)
    y: np.ndarray = field(init=False, repr=False)
    geographic: bool = field(init=False)

    def __post_init__(self) -> None:
        g = self.graph
        self.nodes = tuple(_sort_key(g.nodes))
        self._index = {n: i for i, n in enumerate(self.nodes)}
        n = len(self.nodes)
        best: list[dict[int, float]] = [{} for _ in range(n)]
        for u, v, d in g.edges(data=True):
            if u == v:
                continue
            iu, iv = self._index[u], self._index[v]
            old = best[iu].get(iv)
            if old is None or d["length"] < old:
                best[iu][iv] = float(d["length"])
        deg = np.array([len(b) for b in best], dtype=np.int64)
        width = max(int(deg.max()), 1)
        self.neighbors = np.full((n, width), -1, dtype=np.int64)
        self.lengths = np.full((n, width), np.nan, dtype=np.float64)
        for i, b in enumerate(best):
            for k, j in enumerate(sorted(b)):
                self.neighbors[i, k] = j
                self.lengths[i, k] = b[j]
        self.degree = deg
        self.x = np.array([g.nodes[v]["x"] for v in self.nodes], dtype=np.float64)
        self.y = np.array([g.nodes[v]["y"] for v in self.nodes], dtype=np.float64)
        crs = str(g.graph.get("crs", "")).lower()
        in_range = bool(np.all(np.abs(self.x) <= 180.0) and np.all(np.abs(self.y) <= 90.0))
        self.geographic = ("4326" in crs or "wgs84" in crs or not crs) and in_range
        for a in (self.neighbors, self.lengths, self.degree, self.x, self.y):
            a.flags.writeable = False
        self._dist_cache: dict[int, np.ndarray] = {}
        self._dist_to_cache: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_graph(cls, graph: Any, *, keep_largest_scc: bool = False) -> StreetNetwork:
        """Validate an in-memory graph (e.g. from OSMnx) and compile it."""
        return cls(validate_graph(graph, keep_largest_scc=keep_largest_scc))

    # ------------------------------------------------------------------ structure
    @property
    def n_nodes(self) -> int:
        """How many nodes the network has."""
        return len(self.nodes)

    @property
    def n_edges(self) -> int:
        """Distinct directed ``(u, v)`` moves (parallel edges counted once, self-loops not)."""
        return int(self.degree.sum())

    @property
    def max_degree(self) -> int:
        """Largest distinct out-degree = number of move slots."""
        return int(self.neighbors.shape[1])

    def index(self, node: Hashable) -> int:
        """Index of a node id in the fixed ordering.

        Raises:
            UnknownNodeError: the id is not a node of this graph.
        """
        try:
            return self._index[node]
        except (KeyError, TypeError):
            pass
        if isinstance(node, str) and node.lstrip("-").isdigit() and int(node) in self._index:
            return self._index[int(node)]
        if isinstance(node, int | np.integer) and str(int(node)) in self._index:
            return self._index[str(int(node))]
        close = difflib.get_close_matches(str(node), [str(n) for n in self.nodes], n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise UnknownNodeError(
            f"node {node!r} is not in the street graph ({self.n_nodes} nodes){hint}; use an id from "
            "network.nodes (OSM ids are ints)"
        )

    def node(self, index: int) -> Hashable:
        """Node id at ``index``."""
        i = int(index)
        if not 0 <= i < self.n_nodes:
            raise UnknownNodeError(f"node index {index!r} is out of range 0..{self.n_nodes - 1}")
        return self.nodes[i]

    def out_neighbors(self, index: int) -> np.ndarray:
        """Indices of node ``index``'s distinct out-neighbours, in slot order."""
        return self.neighbors[index, : self.degree[index]]

    def move_mask(self, index: int) -> np.ndarray:
        """``(max_degree,)`` bool: which move slots lead somewhere from node ``index``."""
        return np.arange(self.max_degree) < self.degree[index]

    def edge_index(self) -> tuple[np.ndarray, np.ndarray]:
        """``(2, n_edges)`` int64 source/target indices and ``(n_edges,)`` lengths (e.g. for a GNN)."""
        src = np.repeat(np.arange(self.n_nodes), self.degree)
        valid = self.neighbors >= 0
        return np.stack([src, self.neighbors[valid]]), self.lengths[valid]

    def step_length(self, i: int, j: int) -> float:
        """Length in metres of the move from index ``i`` to index ``j``.

        Raises:
            GraphError: ``j`` is not an out-neighbour of ``i``.
        """
        row = self.neighbors[i, : self.degree[i]]
        hit = np.flatnonzero(row == j)
        if hit.size == 0:
            raise GraphError(
                f"there is no street from node {self.nodes[i]!r} to node {self.nodes[j]!r}; a route must "
                "follow directed edges of the graph"
            )
        return float(self.lengths[i, hit[0]])

    def route_length(self, route: Sequence[Hashable]) -> float:
        """Length in metres of a route given as node ids (consecutive repeats are waits, length 0)."""
        idx = [self.index(n) for n in route]
        return float(sum(self.step_length(a, b) for a, b in zip(idx, idx[1:], strict=False) if a != b))

    # ------------------------------------------------------------------ geometry
    def straight_line(self, i: int | np.ndarray, j: int | np.ndarray) -> np.ndarray:
        """Straight-line distance in metres between node indices (equirectangular on lon/lat).

        Broadcasts over index arrays. On lon/lat graphs uses the equirectangular approximation at
        the pair's mean latitude (error < 0.1 % over a few km); on projected graphs Euclidean.
        """
        x1, y1, x2, y2 = self.x[i], self.y[i], self.x[j], self.y[j]
        if not self.geographic:
            return np.hypot(x2 - x1, y2 - y1)
        lat = np.radians((y1 + y2) / 2.0)
        dx = np.radians(x2 - x1) * np.cos(lat)
        dy = np.radians(y2 - y1)
        return EARTH_RADIUS_M * np.hypot(dx, dy)

    # ------------------------------------------------------------------ shortest paths
    def distances_from(self, source: int) -> np.ndarray:
        """Shortest route length (metres) from node index ``source`` to every node (cached)."""
        hit = self._dist_cache.get(source)
        if hit is None:
            import networkx as nx

            d = nx.single_source_dijkstra_path_length(self.graph, self.nodes[source], weight="length")
            hit = np.array([d[v] for v in self.nodes], dtype=np.float64)
            hit.flags.writeable = False
            self._dist_cache[source] = hit
        return hit

    def distances_to(self, target: int) -> np.ndarray:
        """Shortest route length (metres) from every node to node index ``target`` (cached)."""
        hit = self._dist_to_cache.get(target)
        if hit is None:
            import networkx as nx

            d = nx.single_source_dijkstra_path_length(self.graph.reverse(copy=False), self.nodes[target], weight="length")
            hit = np.array([d[v] for v in self.nodes], dtype=np.float64)
            hit.flags.writeable = False
            self._dist_to_cache[target] = hit
        return hit

    def shortest_length(self, source: Hashable, target: Hashable) -> float:
        """Dijkstra route length in metres between two node ids."""
        return float(self.distances_from(self.index(source))[self.index(target)])

    def trip_shortest_length(self, trip: Trip) -> float:
        """Shortest length of the whole trip: source -> passenger -> destination."""
        return self.shortest_length(trip.source, trip.passenger) + self.shortest_length(trip.passenger, trip.destination)


def load_network(path_or_name: str | os.PathLike[str] | StreetNetwork = "astoria", *, keep_largest_scc: bool = False) -> StreetNetwork:
    """:func:`load_graph` then compile to a :class:`StreetNetwork` (a network passes through)."""
    if isinstance(path_or_name, StreetNetwork):
        return path_or_name
    return StreetNetwork(load_graph(path_or_name, keep_largest_scc=keep_largest_scc))

