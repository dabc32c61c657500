"""TaxiRoutingEnv: drive a taxi over a real street graph to a passenger, then to the destination.

## Description
The taxi starts at a trip's ``source`` node. It must drive along directed streets to the
``passenger`` node, ``pickup``, drive to the ``destination`` node and ``dropoff``. Trips come from
a list (e.g. the real NYC TLC trips mapped onto nodes), a sampler ``rng -> Trip``, or, by default,
uniformly random nodes. Built on the bundled Astoria graph (735 nodes, 1904 directed edges) or any
OSMnx GraphML (see :mod:`precondrl.domains.astoria.data`).

## Action space ``Discrete(D + 3)``, ``D`` = number of move slots (default: the graph's max out-degree; 5 on Astoria)
| id        | name      | effect                                                                     | BN role     |
|-----------|-----------|----------------------------------------------------------------------------|-------------|
| 0..D-1    | move_k    | drive to the k-th distinct out-neighbour (neighbours in ascending node index) | navigation |
| D         | pickup    | passenger boards iff the taxi is at the passenger's node and it is waiting  | structural  |
| D+1       | dropoff   | passenger leaves iff aboard and the taxi is at the destination: success     | structural  |
| D+2       | wait      | nothing                                                                    | inert (SV's no-op) |

A move slot ``k >= degree(taxi node)`` leads nowhere: it is a no-op (the taxi stays, the step
counts, ``info["invalid_move"]`` is True). :meth:`TaxiRoutingEnv.move_mask` / ``info["move_mask"]``
give the valid slots. An illegal ``pickup`` or ``dropoff`` is silently ignored, as in MiniGrid, so
nothing but a placement (SV, SE, SL) or the policy itself stops the taxi from wasting steps on them.

## Observation ``Box(float32, shape=(5,))``
| index | name       | value                                                         |
|-------|------------|---------------------------------------------------------------|
| 0     | taxi       | taxi node index (into ``env.network.nodes``, a fixed sorted order) |
| 1     | passenger  | passenger node index (rides along: equals ``taxi`` while aboard) |
| 2     | destination| destination node index                                        |
| 3     | in_taxi    | 1.0 while the passenger is aboard, else 0.0                   |
| 4     | delivered  | 1.0 once the passenger was dropped at the destination         |

Indices are exact in float32 (up to 2**24 nodes). ``info`` carries ``route_length`` (metres driven
so far), ``steps``, ``move_mask``, ``invalid_move``, ``leg`` (0 to passenger, 1 to destination,
2 delivered), ``trip``, ``shortest_length`` (Dijkstra source -> passenger -> destination) and
``success``; at the end of an episode also ``route``, the visited node ids. :attr:`route` is
always available.

## Rewards
Sparse: ``success_reward`` (default 1.0) on the successful dropoff, 0 otherwise.

## Termination
Terminated on the successful dropoff; truncated after ``horizon`` steps (default 200: on Astoria
the hop diameter is 53, so a fewest-hops trip takes at most 2 * 53 moves + pickup + dropoff).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Hashable, Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from precondrl.core.errors import check_discrete_action
from precondrl.domains.astoria.data import StreetNetwork, Trip, TripError, load_network, validate_graph

__all__ = [
    "DEFAULT_HORIZON",
    "DELIVERED",
    "DEST",
    "IN_TAXI",
    "OBS_DIM",
    "PAX",
    "TAXI",
    "TaxiRoutingEnv",
]

TAXI, PAX, DEST, IN_TAXI, DELIVERED = range(5)
OBS_DIM = 5
DEFAULT_HORIZON = 200

TripSource = Sequence[Trip] | Callable[[np.random.Generator], Trip] | None


def _as_network(graph: Any) -> StreetNetwork:
    if isinstance(graph, StreetNetwork):
        return graph
    if isinstance(graph, str | os.PathLike):
        return load_network(graph)
    return StreetNetwork(validate_graph(graph))


class TaxiRoutingEnv(gym.Env[np.ndarray, int]):
    """Taxi routing on a street graph (see the module docstring for the full spec card).

    Args:
        graph: a :class:`StreetNetwork`, a ``networkx`` graph, a GraphML path or a bundled name.
        trips: a sequence of :class:`Trip` (one drawn uniformly per episode), a sampler
            ``rng -> Trip``, or None for uniform trips (passenger != destination, source != passenger).
        horizon: steps before truncation.
        n_move_slots: number of move slots ``D``; default the graph's max out-degree. A larger value
            keeps the action space fixed across graphs (extra slots are no-ops).
        success_reward: reward of the successful dropoff.
        seed: seeds the env's RNG (trip draws); ``reset(seed=...)`` reseeds it.

    Raises:
        GraphError: the graph is invalid (see :func:`~precondrl.domains.astoria.data.validate_graph`).
        TripError: a bad trip list, horizon or slot count.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        graph: Any = "astoria",
        trips: TripSource = None,
        *,
        horizon: int = DEFAULT_HORIZON,
        n_move_slots: int | None = None,
        success_reward: float = 1.0,
        seed: int | None = None,
    ) -> None:
        self.network = _as_network(graph)
        net = self.network
        if not isinstance(horizon, int | np.integer) or horizon < 1:
            raise TripError(f"horizon must be a positive int, got {horizon!r}")
        d = net.max_degree if n_move_slots is None else n_move_slots
        if not isinstance(d, int | np.integer) or d < net.max_degree:
            raise TripError(
                f"n_move_slots={n_move_slots!r} is smaller than the graph's max out-degree {net.max_degree}; "
                "leave it None or pass at least that many"
            )
        self.horizon = int(horizon)
        self.n_move_slots = int(d)
        self.PICKUP, self.DROPOFF, self.WAIT = self.n_move_slots, self.n_move_slots + 1, self.n_move_slots + 2
        self.action_names = tuple(f"move_{k}" for k in range(self.n_move_slots)) + ("pickup", "dropoff", "wait")
        self.n_actions = self.n_move_slots + 3
        self.action_space = gym.spaces.Discrete(self.n_actions)  # type: ignore[assignment]
        self.observation_space = gym.spaces.Box(
            low=0.0, high=float(max(net.n_nodes - 1, 1)), shape=(OBS_DIM,), dtype=np.float32
        )
        self.success_reward = float(success_reward)
        self._trips: list[Trip] | None = None
        self._sampler: Callable[[np.random.Generator], Trip] | None = None
        if callable(trips):
            self._sampler = trips
        elif trips is not None:
            self._trips = [self._check_trip(t) for t in trips]
            if not self._trips:
                raise TripError("trips is empty; pass at least one Trip, a sampler, or None for uniform trips")
        # padded neighbour/length tables over the slot count (extra slots: -1 / nan)
        pad = self.n_move_slots - net.max_degree
        self._nbr = np.pad(net.neighbors, ((0, 0), (0, pad)), constant_values=-1)
        self._len = np.pad(net.lengths, ((0, 0), (0, pad)), constant_values=np.nan)
        self._masks = self._nbr >= 0
        self._masks.flags.writeable = False
        self._ends = np.arange(net.n_nodes)
        self._done = True
        self._started = False
        if seed is not None:
            super().reset(seed=seed)

    # ------------------------------------------------------------------ trips
    def _check_trip(self, trip: Any) -> Trip:
        try:
            s, p, d = trip
        except (TypeError, ValueError):
            raise TripError(f"a trip is (source, passenger, destination) node ids, got {trip!r}") from None
        net = self.network
        return Trip(net.nodes[net.index(s)], net.nodes[net.index(p)], net.nodes[net.index(d)])

    def _draw_trip(self, options: dict[str, Any] | None) -> Trip:
        opts = options or {}
        if "trip" in opts:
            return self._check_trip(opts["trip"])
        if "trip_index" in opts:
            if self._trips is None:
                raise TripError("options['trip_index'] needs the env to be built with a list of trips")
            i = int(opts["trip_index"])
            if not 0 <= i < len(self._trips):
                raise TripError(f"trip_index {i} is out of range 0..{len(self._trips) - 1}")
            return self._trips[i]
        rng = self.np_random
        if self._sampler is not None:
            return self._check_trip(self._sampler(rng))
        if self._trips is not None:
            return self._trips[int(rng.integers(len(self._trips)))]
        n = self.network.n_nodes
        p = int(rng.integers(n))
        d = int(rng.integers(n - 1)) if n > 1 else 0
        d += int(n > 1 and d >= p)
        s = int(rng.integers(n - 1)) if n > 1 else 0
        s += int(n > 1 and s >= p)
        nodes = self.network.nodes
        return Trip(nodes[s], nodes[p], nodes[d])

    @property
    def trips(self) -> tuple[Trip, ...] | None:
        """The fixed trip list, if the env was built with one."""
        return None if self._trips is None else tuple(self._trips)

    # ------------------------------------------------------------------ state
    def _obs(self) -> np.ndarray:
        o = np.empty(OBS_DIM, dtype=np.float32)
        o[TAXI] = self._taxi
        o[PAX] = self._taxi if self._in_taxi else self._pax
        o[DEST] = self._dest
        o[IN_TAXI] = float(self._in_taxi)
        o[DELIVERED] = float(self._delivered)
        return o

    def move_mask(self) -> np.ndarray:
        """``(n_move_slots,)`` bool: the move slots that lead somewhere from the taxi's node (read-only)."""
        return self._masks[self._taxi]

    @property
    def taxi_node(self) -> Hashable:
        """The id of the node the taxi is at."""
        return self.network.nodes[self._taxi]

    @property
    def target_index(self) -> int:
        """Index of the current leg's goal: the passenger before pickup, the destination after."""
        return self._dest if (self._in_taxi or self._delivered) else self._pax

    @property
    def route(self) -> tuple[Hashable, ...]:
        """Node ids visited so far this episode, starting with the source (waits not repeated)."""
        nodes = self.network.nodes
        return tuple(nodes[i] for i in self._route)

    @property
    def route_length(self) -> float:
        """Metres driven so far this episode."""
        return self._length

    def _info(self, invalid: bool = False) -> dict[str, Any]:
        info: dict[str, Any] = {
            "route_length": self._length,
            "steps": self._t,
            "move_mask": self._masks[self._taxi].copy(),
            "invalid_move": invalid,
            "leg": 2 if self._delivered else int(self._in_taxi),
            "trip": self._trip,
            "shortest_length": self._shortest,
            "success": self._delivered,
        }
        return info

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode. ``options={"trip": (source, passenger, destination)}`` or ``{"trip_index": i}`` fixes the trip."""
        super().reset(seed=seed)
        trip = self._draw_trip(options)
        net = self.network
        self._trip = trip
        self._taxi, self._pax, self._dest = net.index(trip.source), net.index(trip.passenger), net.index(trip.destination)
        self._in_taxi = False
        self._delivered = False
        self._t = 0
        self._length = 0.0
        self._route = [self._taxi]
        self._shortest = net.trip_shortest_length(trip)
        self._done = False
        self._started = True
        return self._obs(), self._info()

    def step(self, action: int) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Move along a slot's edge, or pick up / drop off; see the module docstring for rewards and ends."""
        if not self._started:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self._done:
            raise gym.error.ResetNeeded("the episode has ended (terminated or truncated); call reset()")
        a = check_discrete_action(action, self.n_actions)
        self._t += 1
        reward = 0.0
        terminated = False
        invalid = False
        if a < self.n_move_slots:
            j = int(self._nbr[self._taxi, a])
            if j < 0:
                invalid = True
            else:
                self._length += float(self._len[self._taxi, a])
                self._taxi = j
                self._route.append(j)
        elif a == self.PICKUP:
            if self._taxi == self._pax and not self._in_taxi and not self._delivered:
                self._in_taxi = True
        elif a == self.DROPOFF:
            if self._in_taxi and self._taxi == self._dest:
                self._in_taxi = False
                self._delivered = True
                self._pax = self._dest
                reward = self.success_reward
                terminated = True
        if self._in_taxi:
            self._pax = self._taxi
        truncated = not terminated and self._t >= self.horizon
        self._done = terminated or truncated
        info = self._info(invalid)
        if self._done:
            info["route"] = self.route
        return self._obs(), reward, terminated, truncated, info
