"""Street graphs, TLC trips and the held-out endpoint split of the Astoria routing benchmark.

Graphs are OSMnx-style GraphML files (``x``/``y`` per node, ``length`` in metres per edge). The
bundled ones are rebuilt from OpenStreetMap (see ``data/README.md``):

* ``"astoria"``: the six 2020 neighbourhood areas of Queens community district 1, ``drive``
  network, strongly connected: 735 nodes, 1904 directed edges (1903 distinct ``(u, v)`` pairs,
  one pair has two parallel streets), max out-degree 5.
* ``"astoria-zone7"``: TLC taxi zone 7 ("Astoria") alone: 179 nodes, 454 edges (tests).

Any other OSMnx GraphML (or an in-memory ``networkx`` graph) loads the same way; see
:func:`load_graph`, :func:`load_network` and :func:`graph_from_place`.

Design decisions:

* **Parallel edges.** :func:`load_graph` keeps the multigraph exactly as stored (so edge counts
  match the file). :class:`StreetNetwork` then defines one action slot per *distinct* out-neighbour;
  a move along ``(u, v)`` costs the shortest of the parallel edges, which is also the weight
  ``networkx``'s Dijkstra uses on a multigraph, so routes, lengths and baselines agree.
* **Self-loops** are not action slots (they never shorten a route); they are counted in the graph.
* **Node ids** are relabelled to ``int`` when every id is a decimal integer (OSM ids, as OSMnx
  does); the fixed node ordering is ``sorted(node ids)``, and a node's out-neighbours are ordered
  by that same index.
* **Endpoints.** A trip is ``(source, passenger, destination)``. Its *endpoints* are its two
  goals, the passenger node (goal of leg 1) and the destination node (goal of leg 2). The taxi's
  source is a start, never a goal, and is drawn from all nodes. :func:`split_nodes` holds out 20 %
  of the nodes; training trips draw both endpoints from the training nodes and evaluation trips
  both endpoints from the held-out nodes, so no evaluation endpoint is ever a training goal.
"""

from __future__ import annotations

import csv
import difflib
import math
import os
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from precondrl.core.errors import PrecondError

if TYPE_CHECKING:  # pragma: no cover
    import networkx as nx

__all__ = [
    "BUNDLED_GRAPHS",
    "DATA_DIR",
    "TRIPS_CSV",
    "ZONES_CSV",
    "GraphError",
    "MissingCoordinatesError",
    "MissingEdgeLengthError",
    "NodeSplit",
    "NonPositiveLengthError",
    "NotStronglyConnectedError",
    "StreetNetwork",
    "TlcTrip",
    "Trip",
    "TripError",
    "UnknownNodeError",
    "graph_from_place",
    "load_graph",
    "load_network",
    "load_node_zones",
    "load_tlc_trips",
    "load_trips",
    "make_eval_trips",
    "sample_uniform_pairs",
    "sample_uniform_trips",
    "split_nodes",
    "split_trips",
    "train_trip_sampler",
    "validate_graph",
]

DATA_DIR = Path(__file__).resolve().parent / "data"
BUNDLED_GRAPHS: dict[str, str] = {
    "astoria": "astoria_nta_astoria6_cd1_drive_scc.graphml",
    "astoria-zone7": "astoria_tlczone7_drive_scc.graphml",
}
ZONES_CSV = DATA_DIR / "astoria_nta_astoria6_cd1_drive_scc_node_zones.csv"
TRIPS_CSV = DATA_DIR / "trips" / "fhvhv_2023-02-01_astoria_cd1_intrazone_trips.csv"
EARTH_RADIUS_M = 6_371_008.8


# ------------------------------------------------------------------------------------------ errors
class GraphError(PrecondError, ValueError):
    """A street graph cannot be used for routing (the message names the bad value and the fix)."""


class MissingEdgeLengthError(GraphError):
    """Some edges have no ``length`` attribute."""


class NonPositiveLengthError(GraphError):
    """An edge length is zero, negative, or not a finite number."""


class MissingCoordinatesError(GraphError):
    """A node has no ``x``/``y`` coordinates."""


class NotStronglyConnectedError(GraphError):
    """Some node cannot reach some other node, so a trip could be unsolvable."""


class UnknownNodeError(GraphError, KeyError):
    """A node id is not in the graph."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class TripError(PrecondError, ValueError):
    """A trip, a trip file or a split request is malformed."""


# ------------------------------------------------------------------------------------------ graphs
def _resolve(path_or_name: str | os.PathLike[str]) -> Path:
    s = os.fspath(path_or_name)
    if s in BUNDLED_GRAPHS:
        return DATA_DIR / BUNDLED_GRAPHS[s]
    p = Path(s)
    if not p.is_file():
        raise GraphError(
            f"no GraphML file at {s!r}; pass a path to an OSMnx GraphML file or a bundled name "
            f"({', '.join(sorted(BUNDLED_GRAPHS))})"
        )
    return p


def _to_float(value: Any, what: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise GraphError(f"{what} is {value!r}, which is not a number; fix the GraphML attribute") from None


def _int_ids(graph: nx.MultiDiGraph) -> nx.MultiDiGraph:
    import networkx as nx

    ids = list(graph.nodes)
    if ids and all(isinstance(n, str) and n.lstrip("-").isdigit() for n in ids):
        mapping = {n: int(n) for n in ids}
        if len(set(mapping.values())) == len(ids):
            return nx.relabel_nodes(graph, mapping, copy=True)
    return graph


def _largest_scc(graph: nx.MultiDiGraph) -> nx.MultiDiGraph:
    import networkx as nx

    comp = max(nx.strongly_connected_components(graph), key=len)
    return graph.subgraph(comp).copy()


def validate_graph(graph: Any, *, keep_largest_scc: bool = False) -> nx.MultiDiGraph:
    """Check and normalise a street graph for routing; returns a new ``MultiDiGraph``.

    Casts node ``x``, ``y`` and edge ``length`` to float (GraphML stores them as strings) and
    relabels all-decimal string node ids to int.

    Args:
        graph: a directed ``networkx`` graph (``DiGraph`` or ``MultiDiGraph``) with node ``x``/``y``
            and edge ``length`` in metres.
        keep_largest_scc: keep only the largest strongly connected component instead of raising.

    Raises:
        GraphError: the graph is undirected or empty.
        MissingCoordinatesError: a node lacks ``x`` or ``y``.
        MissingEdgeLengthError: an edge lacks ``length``.
        NonPositiveLengthError: an edge length is <= 0 or not finite.
        NotStronglyConnectedError: some node cannot reach another (and ``keep_largest_scc`` is off).
    """
    import networkx as nx

    if not isinstance(graph, nx.Graph):
        raise GraphError(f"expected a networkx graph, got {type(graph).__name__}; load it with load_graph(path)")
    if not graph.is_directed():
        raise GraphError(
            "the street graph is undirected; routing needs one-way streets: pass graph.to_directed() "
            "(two-way streets become two directed edges) or an OSMnx graph"
        )
    if graph.number_of_nodes() == 0:
        raise GraphError("the street graph has no nodes; check the GraphML file or the OSMnx query")
    g = nx.MultiDiGraph(graph)
    g = _int_ids(g)
    for n, d in g.nodes(data=True):
        if "x" not in d or "y" not in d:
            raise MissingCoordinatesError(
                f"node {n!r} has no x/y coordinates (got attributes {sorted(d)}); every node needs x (lon) and "
                "y (lat) as OSMnx writes them"
            )
        d["x"] = _to_float(d["x"], f"node {n!r}: x")
        d["y"] = _to_float(d["y"], f"node {n!r}: y")
    missing = [(u, v) for u, v, d in g.edges(data=True) if "length" not in d]
    if missing:
        raise MissingEdgeLengthError(
            f"{len(missing)} of {g.number_of_edges()} edges have no 'length' attribute (first: {missing[0]!r}); "
            "add lengths in metres, e.g. osmnx.distance.add_edge_lengths(G), before saving the GraphML"
        )
    for u, v, d in g.edges(data=True):
        length = _to_float(d["length"], f"edge {(u, v)!r}: length")
        if not math.isfinite(length) or length <= 0.0:
            raise NonPositiveLengthError(
                f"edge {(u, v)!r} has length {length!r}; every edge length must be a positive, finite number "
                "of metres: fix or drop that edge"
            )
        d["length"] = length
    if not nx.is_strongly_connected(g):
        if keep_largest_scc:
            g = _largest_scc(g)
        else:
            comps = sorted((len(c) for c in nx.strongly_connected_components(g)), reverse=True)
            raise NotStronglyConnectedError(
                f"the street graph is not strongly connected: {len(comps)} strongly connected components "
                f"(sizes {comps[:5]}{'...' if len(comps) > 5 else ''}), so some trips have no route; pass "
                "keep_largest_scc=True, or keep osmnx.truncate.largest_component(G, strongly=True)"
            )
    return g


def load_graph(path_or_name: str | os.PathLike[str] = "astoria", *, keep_largest_scc: bool = False) -> nx.MultiDiGraph:
    """Read an OSMnx GraphML file (or a bundled graph by name) and validate it.

    Args:
        path_or_name: a path to a ``.graphml`` file, or ``"astoria"`` / ``"astoria-zone7"``.
        keep_largest_scc: keep the largest strongly connected component instead of raising.

    Returns:
        The validated ``networkx.MultiDiGraph`` (parallel edges kept; see the module docstring).

    Raises:
        GraphError: (or a subclass) see :func:`validate_graph`; also for a missing file.
    """
    import networkx as nx

    path = _resolve(path_or_name)
    try:
        graph = nx.read_graphml(path, force_multigraph=True)
    except Exception as exc:  # networkx raises several unrelated types for a broken file
        raise GraphError(f"cannot read GraphML {str(path)!r}: {exc}; is it an OSMnx GraphML file?") from exc
    return validate_graph(graph, keep_largest_scc=keep_largest_scc)


def graph_from_place(query: str | Mapping[str, str], *, network_type: str = "drive", **kwargs: Any) -> nx.MultiDiGraph:
    """Download a city's street network with OSMnx (optional dependency) and validate it.

    Keeps the largest strongly connected component so every trip has a route.

    Args:
        query: an OSMnx place query, e.g. ``"Astoria, Queens, New York, USA"``.
        network_type: OSMnx network type.
        **kwargs: passed to ``osmnx.graph_from_place``.

    Raises:
        ImportError: osmnx is not installed.
    """
    try:
        import osmnx as ox
    except ImportError as exc:  # pragma: no cover - optional dependency
        raise ImportError("graph_from_place needs osmnx: pip install osmnx") from exc
    graph = ox.graph_from_place(query, network_type=network_type, **kwargs)  # pragma: no cover
    return validate_graph(graph, keep_largest_scc=True)  # pragma: no cover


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


# ------------------------------------------------------------------------------------------ trips
class Trip(NamedTuple):
    """One taxi job: start the taxi at ``source``, collect at ``passenger``, deliver at ``destination``.

    Node ids of the street graph. ``passenger`` and ``destination`` are the trip's *endpoints* (goals).
    """

    source: Hashable
    passenger: Hashable
    destination: Hashable


class TlcTrip(NamedTuple):
    """One NYC TLC high-volume for-hire trip, by taxi zone (no coordinates are published)."""

    pickup_datetime: str
    pu_zone: int
    do_zone: int
    trip_miles: float


def load_node_zones(path: str | os.PathLike[str] = ZONES_CSV) -> dict[int, int]:
    """Map OSM node id -> TLC taxi zone id (nodes outside every zone are left out).

    Raises:
        TripError: the file is missing or lacks the ``osmid``/``tlc_zone_id`` columns.
    """
    out: dict[int, int] = {}
    for row in _read_csv(path, ("osmid", "tlc_zone_id")):
        if row["tlc_zone_id"].strip():
            out[int(row["osmid"])] = int(float(row["tlc_zone_id"]))
    return out


def _read_csv(path: str | os.PathLike[str], columns: Sequence[str]) -> list[dict[str, str]]:
    p = Path(path)
    if not p.is_file():
        raise TripError(f"no CSV file at {str(p)!r}; pass the path of the file")
    with p.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        have = reader.fieldnames or []
        lacking = [c for c in columns if c not in have]
        if lacking:
            raise TripError(f"{p.name} lacks the column(s) {lacking} (has {have}); is it the right file?")
        return list(reader)


def load_tlc_trips(path: str | os.PathLike[str] = TRIPS_CSV) -> list[TlcTrip]:
    """The real TLC trips (bundled: the 707 trips of 2023-02-01 inside Queens CD1's zones)."""
    rows = _read_csv(path, ("pickup_datetime", "pu_location_id", "do_location_id", "trip_miles"))
    return [
        TlcTrip(r["pickup_datetime"], int(r["pu_location_id"]), int(r["do_location_id"]), float(r["trip_miles"] or "nan"))
        for r in rows
    ]


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _node_pool(network: StreetNetwork, nodes: Iterable[Hashable] | None) -> np.ndarray:
    if nodes is None:
        return np.arange(network.n_nodes)
    pool = np.array(sorted({network.index(n) for n in nodes}), dtype=np.int64)
    if pool.size == 0:
        raise TripError("the node set to draw from is empty; pass at least one node")
    return pool


def _draw_other(rng: np.random.Generator, pool: np.ndarray, avoid: int) -> int:
    """A uniform node of ``pool`` other than ``avoid`` (``avoid`` itself when it is the only one)."""
    if pool.size == 1:
        return int(pool[0])
    while True:
        k = int(pool[rng.integers(pool.size)])
        if k != avoid:
            return k


def load_trips(
    network: StreetNetwork | None = None,
    *,
    seed: int | np.random.Generator | None = 0,
    endpoints: Iterable[Hashable] | None = None,
    path: str | os.PathLike[str] = TRIPS_CSV,
    zones_path: str | os.PathLike[str] = ZONES_CSV,
) -> list[Trip]:
    """Map the real TLC trips (zone ids) to street-graph trips.

    Each TLC trip's pickup zone gives a passenger node and its drop-off zone a destination node,
    drawn uniformly among the graph's nodes inside that zone (``endpoints`` restricts the draw,
    e.g. to ``split.train``); the two differ when the zone has more than one allowed node. The
    taxi's source is a uniform node of the whole graph other than the passenger. Trips whose zone
    has no allowed node are skipped.

    Args:
        network: the street network (default: the bundled ``"astoria"`` graph).
        seed: an int or a ``np.random.Generator``; the same seed gives the same trips.
        endpoints: node ids allowed as passenger/destination (default all).
        path: TLC trips CSV with ``pu_location_id``/``do_location_id``.
        zones_path: node -> zone table with ``osmid``/``tlc_zone_id``.

    Raises:
        TripError: a file is missing or malformed, or no trip can be mapped.
    """
    net = network if network is not None else load_network("astoria")
    rng = _rng(seed)
    zones = load_node_zones(zones_path)
    allowed = set(_node_pool(net, endpoints).tolist())
    by_zone: dict[int, list[int]] = {}
    for osmid, zone in zones.items():
        try:
            i = net.index(osmid)
        except UnknownNodeError:
            continue
        if i in allowed:
            by_zone.setdefault(zone, []).append(i)
    pools = {z: np.array(sorted(v), dtype=np.int64) for z, v in by_zone.items()}
    everything = np.arange(net.n_nodes)
    out: list[Trip] = []
    for t in load_tlc_trips(path):
        pu, do = pools.get(t.pu_zone), pools.get(t.do_zone)
        if pu is None or do is None:
            continue
        p = int(pu[rng.integers(pu.size)])
        d = _draw_other(rng, do, p)
        s = _draw_other(rng, everything, p)
        out.append(Trip(net.nodes[s], net.nodes[p], net.nodes[d]))
    if not out:
        raise TripError(
            "no TLC trip could be mapped onto the graph: none of its nodes lies in the trips' zones; "
            "pass the zone table of this graph (zones_path=) or use sample_uniform_trips"
        )
    return out


def sample_uniform_pairs(
    network: StreetNetwork, n: int, *, seed: int | np.random.Generator | None = 0, nodes: Iterable[Hashable] | None = None
) -> list[tuple[Hashable, Hashable]]:
    """``n`` uniformly random ``(source, target)`` node pairs with ``source != target`` (one leg each)."""
    _check_count(n)
    rng, pool = _rng(seed), _node_pool(network, nodes)
    if pool.size < 2:
        raise TripError("need at least two nodes to draw distinct (source, target) pairs")
    out = []
    for _ in range(n):
        s = int(pool[rng.integers(pool.size)])
        out.append((network.nodes[s], network.nodes[_draw_other(rng, pool, s)]))
    return out


def sample_uniform_trips(
    network: StreetNetwork,
    n: int,
    *,
    seed: int | np.random.Generator | None = 0,
    endpoints: Iterable[Hashable] | None = None,
    sources: Iterable[Hashable] | None = None,
) -> list[Trip]:
    """``n`` uniform trips: passenger != destination drawn from ``endpoints``, source != passenger from ``sources``."""
    _check_count(n)
    rng = _rng(seed)
    return [_uniform_trip(network, rng, _node_pool(network, endpoints), _node_pool(network, sources)) for _ in range(n)]


def _uniform_trip(network: StreetNetwork, rng: np.random.Generator, ends: np.ndarray, srcs: np.ndarray) -> Trip:
    if ends.size < 2:
        raise TripError("need at least two endpoint nodes so that passenger != destination")
    p = int(ends[rng.integers(ends.size)])
    d = _draw_other(rng, ends, p)
    s = _draw_other(rng, srcs, p)
    return Trip(network.nodes[s], network.nodes[p], network.nodes[d])


def _check_count(n: int) -> None:
    if not isinstance(n, int | np.integer) or n < 1:
        raise TripError(f"the number of trips must be a positive int, got {n!r}")


@dataclass(frozen=True)
class NodeSplit:
    """A seeded partition of the graph's nodes into training and held-out endpoints.

    Attributes:
        train: node ids allowed as training goals (passenger, destination).
        held_out: node ids reserved for evaluation endpoints; never a training goal.
        seed: the seed that produced it.
    """

    train: frozenset[Hashable]
    held_out: frozenset[Hashable]
    seed: int | None

    def is_train_trip(self, trip: Trip) -> bool:
        """Whether both of ``trip``'s endpoints (passenger, destination) are training nodes."""
        return trip.passenger in self.train and trip.destination in self.train

    def is_eval_trip(self, trip: Trip) -> bool:
        """Whether both of ``trip``'s endpoints (passenger, destination) are held-out nodes."""
        return trip.passenger in self.held_out and trip.destination in self.held_out


def split_nodes(network: StreetNetwork, *, held_out_fraction: float = 0.2, seed: int | None = 0) -> NodeSplit:
    """Hold out a seeded ``held_out_fraction`` of the nodes as evaluation endpoints (80/20 by default).

    Raises:
        TripError: the fraction leaves fewer than two nodes on either side.
    """
    if not 0.0 < held_out_fraction < 1.0:
        raise TripError(f"held_out_fraction must be in (0, 1), got {held_out_fraction!r}; the paper uses 0.2")
    n = network.n_nodes
    k = int(round(held_out_fraction * n))
    if k < 2 or n - k < 2:
        raise TripError(
            f"held_out_fraction={held_out_fraction} of {n} nodes leaves {k} held-out and {n - k} training nodes; "
            "each side needs at least two (passenger != destination)"
        )
    perm = np.random.default_rng(seed).permutation(n)
    held = frozenset(network.nodes[i] for i in perm[:k])
    train = frozenset(network.nodes[i] for i in perm[k:])
    return NodeSplit(train=train, held_out=held, seed=seed)


def split_trips(trips: Iterable[Trip], split: NodeSplit) -> tuple[list[Trip], list[Trip]]:
    """Partition trips by their endpoints: (both in ``split.train``, both in ``split.held_out``).

    Trips with one endpoint on each side are dropped from both lists (using them for training would
    make a held-out node a training goal).
    """
    train, held = [], []
    for t in trips:
        if split.is_train_trip(t):
            train.append(t)
        elif split.is_eval_trip(t):
            held.append(t)
    return train, held


def make_eval_trips(
    network: StreetNetwork, split: NodeSplit, n: int = 5000, *, seed: int | np.random.Generator | None = 1
) -> list[Trip]:
    """``n`` held-out evaluation trips: passenger and destination from ``split.held_out``, any source."""
    return sample_uniform_trips(network, n, seed=seed, endpoints=split.held_out)


def train_trip_sampler(
    network: StreetNetwork, split: NodeSplit, *, real_trips: Sequence[Trip] | None = None, real_fraction: float = 0.0
) -> Callable[[np.random.Generator], Trip]:
    """A sampler ``rng -> Trip`` of training trips whose endpoints are training nodes only.

    Args:
        network: the street network.
        split: the node split; held-out nodes are never drawn as passenger or destination.
        real_trips: optional mapped TLC trips (e.g. ``load_trips(network, endpoints=split.train)``);
            any with a held-out endpoint is rejected.
        real_fraction: probability of drawing one of ``real_trips`` instead of a uniform trip.

    Raises:
        TripError: a real trip has a held-out endpoint, or ``real_fraction`` needs trips that were not given.
    """
    if not 0.0 <= real_fraction <= 1.0:
        raise TripError(f"real_fraction must be in [0, 1], got {real_fraction!r}")
    real = list(real_trips or ())
    bad = [t for t in real if not split.is_train_trip(t)]
    if bad:
        raise TripError(
            f"{len(bad)} real trips have a held-out endpoint (first: {bad[0]!r}); map them with "
            "load_trips(network, endpoints=split.train) or filter with split_trips"
        )
    if real_fraction > 0.0 and not real:
        raise TripError("real_fraction > 0 but no real_trips were given")
    ends = _node_pool(network, split.train)
    srcs = np.arange(network.n_nodes)

    def sample(rng: np.random.Generator) -> Trip:
        if real and rng.random() < real_fraction:
            return real[int(rng.integers(len(real)))]
        return _uniform_trip(network, rng, ends, srcs)

    return sample
