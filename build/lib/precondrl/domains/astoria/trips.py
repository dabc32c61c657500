"""Trips of the Astoria routing benchmark: the real TLC trips, uniform draws and the held-out endpoint split.

A trip is ``(source, passenger, destination)``; its endpoints are the passenger and the
destination (the two goals). :func:`split_nodes` holds out a fraction of the nodes, and training
and evaluation trips draw both endpoints from their own side (see
:mod:`precondrl.domains.astoria.data`, which re-exports this module).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from precondrl.core.errors import PrecondError
from precondrl.domains.astoria.graphs import TRIPS_CSV, ZONES_CSV, UnknownNodeError
from precondrl.domains.astoria.network import StreetNetwork, load_network

__all__ = [
    "NodeSplit",
    "TlcTrip",
    "Trip",
    "TripError",
    "load_node_zones",
    "load_tlc_trips",
    "load_trips",
    "make_eval_trips",
    "sample_uniform_pairs",
    "sample_uniform_trips",
    "split_nodes",
    "split_trips",
    "train_trip_sampler",
]


class TripError(PrecondError, ValueError):
    """A trip, a trip file or a split request is malformed."""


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
