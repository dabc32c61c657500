"""Street graphs of the Astoria routing benchmark: the bundled files, loading and validation.

Graphs are OSMnx-style GraphML files (``x``/``y`` per node, ``length`` in metres per edge);
:func:`validate_graph` checks one (lengths, coordinates, strong connectivity) and raises a
:class:`GraphError` subclass that names the bad value and the fix. The design decisions (parallel
edges, self-loops, node ids) are in :mod:`precondrl.domains.astoria.data`, which re-exports this
module.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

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
    "NonPositiveLengthError",
    "NotStronglyConnectedError",
    "UnknownNodeError",
    "graph_from_place",
    "load_graph",
    "validate_graph",
]

DATA_DIR = Path(__file__).resolve().parent / "data"
BUNDLED_GRAPHS: dict[str, str] = {
    "astoria": "astoria_nta_astoria6_cd1_drive_scc.graphml",
    "astoria-zone7": "astoria_tlczone7_drive_scc.graphml",
}
ZONES_CSV = DATA_DIR / "astoria_nta_astoria6_cd1_drive_scc_node_zones.csv"
TRIPS_CSV = DATA_DIR / "trips" / "fhvhv_2023-02-01_astoria_cd1_intrazone_trips.csv"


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

