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

The code lives in three modules, all re-exported here: :mod:`.graphs` (bundled files, loading,
validation, the graph errors), :mod:`.network` (:class:`StreetNetwork`) and :mod:`.trips` (TLC
trips, uniform draws, the split).
"""

from __future__ import annotations

from precondrl.domains.astoria.graphs import (
    BUNDLED_GRAPHS,
    DATA_DIR,
    TRIPS_CSV,
    ZONES_CSV,
    GraphError,
    MissingCoordinatesError,
    MissingEdgeLengthError,
    NonPositiveLengthError,
    NotStronglyConnectedError,
    UnknownNodeError,
    graph_from_place,
    load_graph,
    validate_graph,
)
from precondrl.domains.astoria.network import EARTH_RADIUS_M, StreetNetwork, load_network
from precondrl.domains.astoria.trips import (
    NodeSplit,
    TlcTrip,
    Trip,
    TripError,
    load_node_zones,
    load_tlc_trips,
    load_trips,
    make_eval_trips,
    sample_uniform_pairs,
    sample_uniform_trips,
    split_nodes,
    split_trips,
    train_trip_sampler,
)

__all__ = [
    "BUNDLED_GRAPHS",
    "DATA_DIR",
    "EARTH_RADIUS_M",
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
