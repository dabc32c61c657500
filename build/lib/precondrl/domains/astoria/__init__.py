"""Taxi routing on the real Astoria (Queens, NYC) street network (paper section "Experiments beyond embodied tasks").

Modules:
* :mod:`.data`: GraphML loading and validation, :class:`StreetNetwork`, TLC trips, the held-out endpoint split;
* :mod:`.env`: :class:`TaxiRoutingEnv` (spec card in its docstring);
* :mod:`.bn`: the precondition BN of Figure 4c and :func:`target_node` (g*'s node);
* :mod:`.baselines`: Dijkstra and the greedy geometric walker;
* :mod:`.metrics`: success, Dijkstra match, path ratio, SPL.

Needs ``networkx`` (the ``graph`` extra). Street data (c) OpenStreetMap contributors, ODbL 1.0;
trips from NYC TLC trip records (see ``data/README.md``).

Example:
    >>> from precondrl.domains.astoria import make_env
    >>> env = make_env("se", graph="astoria-zone7")  # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym

from precondrl.domains.astoria.baselines import (
    EpisodeResult,
    GreedyPolicy,
    ShortestPathPolicy,
    WalkResult,
    dijkstra_route,
    dijkstra_trip_route,
    greedy_reference,
    greedy_route,
    greedy_trip_route,
    run_episode,
)
from precondrl.domains.astoria.bn import make_bn, target_node
from precondrl.domains.astoria.data import (
    GraphError,
    MissingCoordinatesError,
    MissingEdgeLengthError,
    NodeSplit,
    NonPositiveLengthError,
    NotStronglyConnectedError,
    StreetNetwork,
    TlcTrip,
    Trip,
    TripError,
    UnknownNodeError,
    graph_from_place,
    load_graph,
    load_network,
    load_node_zones,
    load_tlc_trips,
    load_trips,
    make_eval_trips,
    sample_uniform_pairs,
    sample_uniform_trips,
    split_nodes,
    split_trips,
    train_trip_sampler,
    validate_graph,
)
from precondrl.domains.astoria.env import DEFAULT_HORIZON, TaxiRoutingEnv
from precondrl.domains.astoria.metrics import (
    RoutingMetrics,
    dijkstra_match,
    path_ratio,
    path_ratios,
    route_lengths,
    spl,
    success_rate,
    summarize,
)

__all__ = [
    "DEFAULT_HORIZON",
    "EpisodeResult",
    "GraphError",
    "GreedyPolicy",
    "MissingCoordinatesError",
    "MissingEdgeLengthError",
    "NodeSplit",
    "NonPositiveLengthError",
    "NotStronglyConnectedError",
    "RoutingMetrics",
    "ShortestPathPolicy",
    "StreetNetwork",
    "TaxiRoutingEnv",
    "TlcTrip",
    "Trip",
    "TripError",
    "UnknownNodeError",
    "WalkResult",
    "dijkstra_match",
    "dijkstra_route",
    "dijkstra_trip_route",
    "graph_from_place",
    "greedy_reference",
    "greedy_route",
    "greedy_trip_route",
    "load_graph",
    "load_network",
    "load_node_zones",
    "load_tlc_trips",
    "load_trips",
    "make_bn",
    "make_env",
    "make_eval_trips",
    "path_ratio",
    "path_ratios",
    "route_lengths",
    "run_episode",
    "sample_uniform_pairs",
    "sample_uniform_trips",
    "spl",
    "split_nodes",
    "split_trips",
    "success_rate",
    "summarize",
    "target_node",
    "train_trip_sampler",
    "validate_graph",
]

Placement = Literal["raw", "baseline", "maskable_ppo", "sv", "se", "sl"]


def make_env(
    placement: Placement = "se",
    *,
    graph: Any = "astoria",
    trips: Any = None,
    horizon: int = DEFAULT_HORIZON,
    n_move_slots: int | None = None,
    seed: int | None = None,
    tracer: Any = None,
    features: bool = True,
) -> gym.Env[Any, Any]:
    """Build the taxi-routing env for a placement (same conventions as ObstructedMaze's ``make_env``).

    * ``raw``: the bare :class:`TaxiRoutingEnv`;
    * ``baseline`` / ``maskable_ppo``: an :class:`~precondrl.placements.Observer`;
    * ``sv``: a :class:`~precondrl.placements.Verifier` (full action space);
    * ``se``: an :class:`~precondrl.placements.Enforcer` (``Discrete(D)``, the move slots), plus g*
      appended (``{"obs", "precond"}``) when ``features``;
    * ``sl``: an Observer with phi, sigma and g* appended when ``features``.

    Raises:
        ValueError: an unknown placement.
    """
    from precondrl.placements.wrappers import Enforcer, Observer, PreconditionFeatures, Verifier

    env: gym.Env[Any, Any] = TaxiRoutingEnv(graph, trips, horizon=horizon, n_move_slots=n_move_slots, seed=seed)
    if placement == "raw":
        return env
    bn = make_bn(env)
    if placement == "se":
        env = Enforcer(env, bn, tracer=tracer)
        return PreconditionFeatures(env, include="subgoal") if features else env
    if placement == "sv":
        return Verifier(env, bn, tracer=tracer)
    if placement == "sl":
        env = Observer(env, bn, tracer=tracer)
        return PreconditionFeatures(env, include="all") if features else env
    if placement in ("baseline", "maskable_ppo"):
        return Observer(env, bn, tracer=tracer)
    raise ValueError(f"unknown placement {placement!r}; use one of raw, baseline, maskable_ppo, sv, se, sl")
