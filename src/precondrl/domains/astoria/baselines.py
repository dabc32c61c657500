"""Reference routers: Dijkstra on the full map and a greedy geometric walker.

* :func:`dijkstra_route` / :func:`dijkstra_trip_route`: ``networkx.dijkstra_path`` with
  ``weight="length"``; the optimum every metric is measured against.
* :func:`greedy_route` / :func:`greedy_trip_route`: at each step move to the out-neighbour that is
  closest in a straight line (equirectangular metres on lon/lat) to the target, preferring
  neighbours not yet visited on this leg. When every out-neighbour was already visited it takes
  the least-visited one, ties broken by distance (``fallback="least_visited"``, the default), or
  the closest one anyway (``fallback="closest"``, which can cycle between visited nodes: on
  Astoria about 4 % of uniform legs then hit the cap). The walk stops at the target or after
  ``max_steps`` moves (default: the number of nodes), and reports whether it arrived. Remaining
  ties are broken by slot order.
* :func:`greedy_reference`: the issue's reference measurement (uniform node pairs, one leg each).
* :func:`vin_reference_policy`: the value-iteration net (:class:`~precondrl.agents.goal_vin.GoalVIN`)
  with no learning, as a reference for the GoalVIN variants: ``"untrained"`` keeps the move costs
  of its initialisation, ``"lengths"`` sets them to the edge lengths (its backups are then
  Bellman-Ford, and it drives Dijkstra's routes).

:class:`GreedyPolicy` and :class:`ShortestPathPolicy` drive a :class:`TaxiRoutingEnv` from its
observations (returning a move slot, which is also the SE navigation index), and
:func:`run_episode` rolls any such policy out.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np

from precondrl.core.trace import episode_counts
from precondrl.domains.astoria.bn import target_node
from precondrl.domains.astoria.data import StreetNetwork, Trip, sample_uniform_pairs
from precondrl.domains.astoria.env import DELIVERED, DEST, IN_TAXI, PAX, TAXI
from precondrl.domains.astoria.metrics import RoutingMetrics, summarize

if TYPE_CHECKING:
    from precondrl.agents.goal_vin import GoalVIN
    from precondrl.domains.astoria.gnn_policy import QTablePolicy

__all__ = [
    "EpisodeResult",
    "GreedyPolicy",
    "LegVisits",
    "ShortestPathPolicy",
    "WalkResult",
    "dijkstra_route",
    "dijkstra_trip_route",
    "greedy_reference",
    "greedy_route",
    "greedy_trip_route",
    "run_episode",
    "vin_reference_policy",
]

Fallback = Literal["closest", "least_visited"]
VinCosts = Literal["untrained", "lengths"]
VIN_COSTS = ("untrained", "lengths")


@dataclass(frozen=True)
class WalkResult:
    """A route (node ids, source first), its length in metres and whether it reached the target."""

    route: tuple[Hashable, ...]
    length: float
    reached: bool


def dijkstra_route(network: StreetNetwork, source: Hashable, target: Hashable) -> list[Hashable]:
    """Shortest route (node ids, both ends included) by ``networkx.dijkstra_path(weight="length")``."""
    import networkx as nx

    s, t = network.nodes[network.index(source)], network.nodes[network.index(target)]
    return list(nx.dijkstra_path(network.graph, s, t, weight="length"))


def dijkstra_trip_route(network: StreetNetwork, trip: Trip) -> list[Hashable]:
    """Shortest route source -> passenger -> destination (the passenger node appears once)."""
    a = dijkstra_route(network, trip.source, trip.passenger)
    b = dijkstra_route(network, trip.passenger, trip.destination)
    return a + b[1:]


def _check_fallback(fallback: str) -> None:
    if fallback not in ("closest", "least_visited"):
        raise ValueError(f"fallback must be 'closest' or 'least_visited', got {fallback!r}")


def _greedy_choice(network: StreetNetwork, here: int, target: int, visits: dict[int, int], fallback: str) -> int:
    """Slot index of the greedy move from ``here`` towards ``target``."""
    nbrs = network.out_neighbors(here)
    dist = network.straight_line(nbrs, np.full(nbrs.shape, target))
    fresh = np.array([visits.get(int(j), 0) == 0 for j in nbrs])
    if fresh.any():
        return int(np.flatnonzero(fresh)[np.argmin(dist[fresh])])
    if fallback == "closest":
        return int(np.argmin(dist))
    count = np.array([visits[int(j)] for j in nbrs])
    return int(np.lexsort((dist, count))[0])


def greedy_route(
    network: StreetNetwork,
    source: Hashable,
    target: Hashable,
    *,
    max_steps: int | None = None,
    fallback: Fallback = "least_visited",
) -> WalkResult:
    """Walk greedily from ``source`` to ``target`` (see the module docstring for the rule).

    Args:
        network: the street network.
        source: the start node's id.
        target: the goal node's id.
        max_steps: move cap; default ``network.n_nodes``.
        fallback: what to do when every out-neighbour was visited: ``"closest"`` or ``"least_visited"``.
    """
    _check_fallback(fallback)
    cap = network.n_nodes if max_steps is None else int(max_steps)
    here, goal = network.index(source), network.index(target)
    visits = {here: 1}
    route = [here]
    length = 0.0
    while here != goal and len(route) - 1 < cap:
        k = _greedy_choice(network, here, goal, visits, fallback)
        length += float(network.lengths[here, k])
        here = int(network.neighbors[here, k])
        visits[here] = visits.get(here, 0) + 1
        route.append(here)
    return WalkResult(tuple(network.nodes[i] for i in route), length, here == goal)


def greedy_trip_route(
    network: StreetNetwork, trip: Trip, *, max_steps: int | None = None, fallback: Fallback = "least_visited"
) -> WalkResult:
    """Greedy walk source -> passenger, then passenger -> destination (visits reset per leg)."""
    a = greedy_route(network, trip.source, trip.passenger, max_steps=max_steps, fallback=fallback)
    if not a.reached:
        return a
    b = greedy_route(network, trip.passenger, trip.destination, max_steps=max_steps, fallback=fallback)
    return WalkResult(a.route + b.route[1:], a.length + b.length, b.reached)


def greedy_reference(
    network: StreetNetwork, n_pairs: int = 2000, *, seed: int | np.random.Generator | None = 0, fallback: Fallback = "least_visited"
) -> RoutingMetrics:
    """Greedy walker vs Dijkstra on ``n_pairs`` uniformly random ``(source, target)`` pairs, one leg each."""
    pairs = sample_uniform_pairs(network, n_pairs, seed=seed)
    walks = [greedy_route(network, s, t, fallback=fallback) for s, t in pairs]
    return summarize([w.reached for w in walks], [w.length for w in walks], [network.shortest_length(s, t) for s, t in pairs])


class LegVisits:
    """How often each node was visited on the current leg of an episode (the walkers' visited set).

    A new target starts a new leg (the visits are forgotten); a node counts once per arrival, so
    steps that stay on it (a pickup or dropoff firing) do not count again.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget every leg (a new episode)."""
        self.target: int | None = None
        self.counts: dict[int, int] = {}
        self._last: int | None = None

    def visit(self, here: int, target: int) -> dict[int, int]:
        """Count the taxi at ``here`` on its leg to ``target``; the leg's visit counts by node."""
        if target != self.target:
            self.target, self.counts, self._last = target, {}, None
        if here != self._last:
            self.counts[here] = self.counts.get(here, 0) + 1
            self._last = here
        return self.counts


class _EnvPolicy:
    """Shared plumbing: read the taxi and target from an observation; optionally fire pickup/dropoff."""

    def __init__(self, network: StreetNetwork, *, structural: bool = False, n_move_slots: int | None = None) -> None:
        self.network = network
        self.structural = structural
        d = network.max_degree if n_move_slots is None else int(n_move_slots)
        self.pickup, self.dropoff = d, d + 1

    def reset(self) -> None:
        """Forget per-episode memory."""

    def _structural_action(self, o: np.ndarray) -> int | None:
        taxi = int(o[TAXI])
        if o[IN_TAXI] < 0.5 and o[DELIVERED] < 0.5 and taxi == int(o[PAX]):
            return self.pickup
        if o[IN_TAXI] > 0.5 and taxi == int(o[DEST]):
            return self.dropoff
        return None

    def __call__(self, obs: np.ndarray) -> int:
        """The env action for ``obs``: a legal pickup/dropoff (with ``structural``), else :meth:`move`."""
        o = np.asarray(obs)
        if self.structural:
            a = self._structural_action(o)
            if a is not None:
                return a
        return self.move(int(o[TAXI]), int(target_node(o)))

    def move(self, here: int, target: int) -> int:  # pragma: no cover - abstract
        """The move slot to take from node index ``here`` towards node index ``target``."""
        raise NotImplementedError


class GreedyPolicy(_EnvPolicy):
    """The greedy walker as an env policy: ``policy(obs) -> move slot``.

    Args:
        network: the env's street network.
        structural: also return pickup/dropoff when they are due (for the raw env / Observer);
            leave False under SE/SV, which fire them.
        n_move_slots: the env's ``n_move_slots`` when it was enlarged.
        fallback: see :func:`greedy_route`.
    """

    def __init__(
        self,
        network: StreetNetwork,
        *,
        structural: bool = False,
        n_move_slots: int | None = None,
        fallback: Fallback = "least_visited",
    ) -> None:
        super().__init__(network, structural=structural, n_move_slots=n_move_slots)
        _check_fallback(fallback)
        self.fallback = fallback
        self.reset()

    def reset(self) -> None:
        """Forget the visits (a new episode)."""
        self._legs = LegVisits()

    def move(self, here: int, target: int) -> int:
        """The greedy move slot from ``here`` towards ``target`` (visits counted per leg)."""
        visits = self._legs.visit(here, target)
        if here == target:
            return 0
        return _greedy_choice(self.network, here, target, visits, self.fallback)


class ShortestPathPolicy(_EnvPolicy):
    """Follow Dijkstra's next hop to the current target: ``policy(obs) -> move slot``."""

    def move(self, here: int, target: int) -> int:
        """The move slot of Dijkstra's next hop from ``here`` to ``target`` (0 once there)."""
        if here == target:
            return 0
        net = self.network
        to_go = net.distances_to(target)
        k = net.degree[here]
        cost = net.lengths[here, :k] + to_go[net.neighbors[here, :k]]
        return int(np.argmin(cost))


@dataclass(frozen=True)
class EpisodeResult:
    """One rolled-out episode: success, metres driven, Dijkstra metres, steps, route (node ids).

    ``trace_counts``: the placement wrapper's event counts of the episode (``info["precond"]["episode"]``;
    empty for an env without one).
    """

    success: bool
    length: float
    shortest: float
    steps: int
    route: tuple[Hashable, ...]
    trip: Trip
    trace_counts: dict[str, int] = field(default_factory=dict)


def run_episode(
    env: gym.Env[Any, Any],
    policy: Callable[[Any], int],
    *,
    trip: Trip | Sequence[Hashable] | None = None,
    seed: int | None = None,
) -> EpisodeResult:
    """Roll ``policy`` out for one episode of a (possibly wrapped) :class:`TaxiRoutingEnv`.

    ``policy`` receives the flat observation (``obs["obs"]`` when a
    :class:`~precondrl.placements.PreconditionFeatures` wrapper made it a dict). Under SE the
    policy's move slot is the navigation index; under SV/raw it is the env action.
    """
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()
    obs, info = env.reset(seed=seed, options=None if trip is None else {"trip": tuple(trip)})
    done = False
    while not done:
        o = obs["obs"] if isinstance(obs, dict) else obs
        obs, _, terminated, truncated, info = env.step(policy(o))
        done = terminated or truncated
    return EpisodeResult(
        success=bool(info["success"]),
        length=float(info["route_length"]),
        shortest=float(info["shortest_length"]),
        steps=int(info["steps"]),
        route=tuple(info["route"]),
        trip=info["trip"],
        trace_counts=episode_counts(info),
    )


@cache
def _edge_length_vin() -> type[GoalVIN]:
    """:class:`GoalVIN` whose move costs are the edge lengths (defined on first use: torch is optional)."""
    import torch

    from precondrl.agents.goal_vin import GoalVIN
    from precondrl.agents.graph_tensors import GraphTensors

    class EdgeLengthVIN(GoalVIN):
        """A :class:`GoalVIN` that costs every move its edge length (in ``cost_unit`` metres).

        Nothing is learned: the max-plus backups over these costs are Bellman-Ford, so once they reach
        their fixed point the values are minus the shortest-route lengths to the goal.
        """

        def move_costs(self, graph: GraphTensors) -> torch.Tensor:
            return graph.cost

    return EdgeLengthVIN


def vin_reference_policy(
    network: StreetNetwork,
    costs: VinCosts = "lengths",
    *,
    seed: int = 0,
    hidden: int = 32,
    iterations: int = 80,
    backup: str = "gather",
    cost_unit: float = 100.0,
) -> QTablePolicy:
    """A :class:`~precondrl.agents.goal_vin.GoalVIN` that was never trained, as a greedy env policy.

    ``policy(obs) -> move slot``, like :class:`ShortestPathPolicy` (drive it under SE). The net is
    built exactly as :class:`~precondrl.domains.astoria.gnn_trainer.GNNHERTrainer` builds its online net for
    ``arch="vin"`` (``torch.manual_seed(seed)``, then ``GoalVIN(hidden, iterations, backup=backup)``),
    inside a forked torch RNG so the caller's stream is left alone.

    Args:
        network: the street network.
        costs: ``"untrained"``: the move costs of that initialisation (the variant's starting point);
            ``"lengths"``: every move costs its edge length (the net's cost model set to the truth, no
            learning: Bellman-Ford, so it drives shortest routes once ``iterations`` covers the
            longest one in moves, 57 on Astoria).
        seed: the torch seed of the initialisation (a training run's ``seed``).
        hidden: GoalVIN's hidden width (a run's ``hidden``).
        iterations: GoalVIN's backups per forward pass (a run's ``iterations``).
        backup: GoalVIN's backup implementation (a run's ``vin_backup``).
        cost_unit: metres per cost unit (a run's ``cost_unit``).

    Raises:
        ValueError: ``costs`` is neither ``"untrained"`` nor ``"lengths"``.
        GNNConfigError: a bad ``hidden``, ``iterations``, ``backup`` or ``cost_unit``.
    """
    import torch

    from precondrl.agents.goal_vin import GoalVIN
    from precondrl.agents.graph_tensors import GraphTensors
    from precondrl.domains.astoria.gnn_policy import QTablePolicy

    if costs not in VIN_COSTS:
        raise ValueError(f"costs must be 'untrained' or 'lengths', got {costs!r}")
    cls = GoalVIN if costs == "untrained" else _edge_length_vin()
    with torch.random.fork_rng():
        torch.manual_seed(int(seed))
        model = cls(hidden, iterations, backup=backup)
    model.requires_grad_(False)
    return QTablePolicy(model, GraphTensors(network, cost_unit=cost_unit))
