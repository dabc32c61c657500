"""Train the GNN + HER policy under SE / SV / SL on a street graph and evaluate it on held-out trips.

Evaluation trips come from :func:`~precondrl.domains.astoria.make_eval_trips` on the same seeded
:func:`~precondrl.domains.astoria.split_nodes` split the trainer uses, so no evaluation endpoint
(passenger or destination) is ever a training goal (HER relabelling is restricted to training
nodes as well). Nothing is tuned on these trips.

* SE: the navigation policy under an :class:`~precondrl.placements.Enforcer` (as trained);
* SV: the BN-unaware navigation policy under a :class:`~precondrl.placements.Verifier`;
* SL: the joint argmax of the navigation Q and P_psi under an :class:`~precondrl.placements.Observer`
  (no mask; illegal firings are counted).

The greedy geometric walker and Dijkstra (:class:`ShortestPathPolicy`) are evaluated on the very
same trips under an Enforcer as reference rows.

Example:
    >>> res = run_experiment("se", graph="astoria-zone7", steps=20_000, n_eval=200)  # doctest: +SKIP
    >>> res["agent"]["success_rate"]  # doctest: +SKIP
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from precondrl.agents.graph_tensors import GNNConfigError
from precondrl.core.trace import EpisodeCounts, Tracer, add_counts, episode_counts
from precondrl.domains.astoria.baselines import GreedyPolicy, ShortestPathPolicy, run_episode
from precondrl.domains.astoria.data import Trip, make_eval_trips
from precondrl.domains.astoria.gnn_config import GNNHERConfig, GNNPlacement
from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer
from precondrl.domains.astoria.metrics import summarize

__all__ = ["evaluate_policy", "evaluate_trainer", "reference_rows", "run_experiment"]


def _row(results: Sequence[Any], *, env_steps: int = 0, wall_s: float = 0.0, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    m = summarize([r[0] for r in results], [r[1] for r in results], [r[2] for r in results])
    row = {
        "success_rate": m.success,
        "dijkstra_match": m.dijkstra_match,
        "path_ratio": m.path_ratio,
        "path_ratio_median": m.path_ratio_median,
        "spl": m.spl,
        "n_trips": m.n,
        "env_steps": int(env_steps),
        "wall_s": float(wall_s),
    }
    row.update(extra or {})
    return row


def evaluate_policy(
    network: Any, policy: Callable[[np.ndarray], int], trips: Sequence[Trip], *, placement: str = "se", horizon: int = 200,
    tracer: Tracer | None = None,
) -> dict[str, Any]:
    """Roll a navigation policy (``obs -> move slot``) over ``trips`` under SE or SV.

    The row's ``trace_counts`` sums the wrapper's event counts over the trips; ``tracer`` receives
    every event (each pickup and dropoff, with the rule and the predicate values that allowed it).

    Raises:
        GNNConfigError: ``placement`` is not ``se`` or ``sv``.
    """
    from precondrl.domains.astoria import make_env

    if placement not in ("se", "sv"):
        raise GNNConfigError(f"evaluate_policy handles 'se' and 'sv', got {placement!r}")
    kind: Any = placement
    env = make_env(kind, graph=network, trips=list(trips), horizon=horizon, features=False, tracer=tracer)
    t0 = time.time()
    res, counts = [], EpisodeCounts()
    for trip in trips:
        r = run_episode(env, policy, trip=trip)
        res.append((r.success, r.length, r.shortest))
        add_counts(counts, r.trace_counts)
    return _row(res, wall_s=time.time() - t0, extra={"trace_counts": counts})


def _evaluate_sl(trainer: GNNHERTrainer, trips: Sequence[Trip], horizon: int, tracer: Tracer | None = None) -> dict[str, Any]:
    from precondrl.domains.astoria import make_env
    from precondrl.domains.astoria.bn import target_node

    env = make_env("sl", graph=trainer.network, trips=list(trips), horizon=horizon, tracer=tracer)
    pol = trainer.policy
    res, counts = [], EpisodeCounts()
    for trip in trips:
        pol.reset()
        obs, info = env.reset(options={"trip": tuple(trip)})
        done = False
        while not done:
            o = obs["obs"]
            row = pol.row(int(o[0]), int(target_node(o)))
            a = trainer.sl_action(obs, row)
            if pol.epsilon > 0.0 and pol.rng.random() < pol.epsilon:
                a = int(pol.rng.choice(np.flatnonzero(np.isfinite(row))))  # a random move
            obs, _, term, trunc, info = env.step(a)
            done = term or trunc
        add_counts(counts, episode_counts(info))
        res.append((bool(info["success"]), float(info["route_length"]), float(info["shortest_length"])))
    return _row(res, extra={"illegal_firings": counts["illegal"], "legal_firings": counts["fired"], "trace_counts": counts})


def evaluate_trainer(
    trainer: GNNHERTrainer, trips: Sequence[Trip], *, placement: str | None = None, epsilon: float = 0.0, seed: int = 0,
    tracer: Tracer | None = None, avoid_revisits: bool = False,
) -> dict[str, Any]:
    """Evaluate a trained :class:`GNNHERTrainer` on ``trips`` (its own placement by default).

    ``epsilon`` > 0 takes a random valid move with that probability (seeded by ``seed``); 0 is greedy.
    ``tracer`` receives every structural event of the evaluation (the row's ``trace_counts`` counts them).
    ``avoid_revisits`` keeps a visited set per leg (:class:`~precondrl.domains.astoria.gnn_policy.QTablePolicy`;
    the ``*_visited`` variants), recorded in the row.
    """
    p = trainer.config.placement if placement is None else placement
    pol = trainer.policy
    pol.clear()
    pol.epsilon, pol.rng = float(epsilon), np.random.default_rng(seed)
    pol.avoid_revisits = bool(avoid_revisits)
    goals = {trainer.network.index(t.passenger) for t in trips} | {trainer.network.index(t.destination) for t in trips}
    t0 = time.time()
    pol.precompute(sorted(goals))  # one GNN forward per distinct goal
    if p == "sl":
        row = _evaluate_sl(trainer, trips, trainer.config.horizon, tracer)
    else:
        row = evaluate_policy(trainer.network, pol, trips, placement=p, horizon=trainer.config.horizon, tracer=tracer)
    pol.epsilon, pol.avoid_revisits = 0.0, False
    row["eval_epsilon"] = float(epsilon)
    if avoid_revisits:
        row["avoid_revisits"] = True
    row["eval_wall_s"] = time.time() - t0
    row["env_steps"] = trainer.env_steps
    row["wall_s"] = trainer.wall_s
    row["updates"] = trainer.updates
    return row


def reference_rows(network: Any, trips: Sequence[Trip], *, horizon: int = 200) -> dict[str, dict[str, Any]]:
    """Greedy geometric walker and Dijkstra on the same trips (under SE)."""
    return {
        "greedy": evaluate_policy(network, GreedyPolicy(network), trips, placement="se", horizon=horizon),
        "dijkstra": evaluate_policy(network, ShortestPathPolicy(network), trips, placement="se", horizon=horizon),
    }


def run_experiment(
    placement: GNNPlacement = "se",
    *,
    graph: str = "astoria",
    seed: int = 0,
    steps: int = 1_000_000,
    n_eval: int = 5000,
    eval_seed: int = 1,
    run_dir: str | os.PathLike[str] | None = None,
    config: GNNHERConfig | None = None,
    references: bool = True,
    **overrides: Any,
) -> dict[str, Any]:
    """Train (or resume) under ``placement`` for ``steps`` env steps, then evaluate on held-out trips.

    Args:
        placement: ``se``, ``sv`` or ``sl``.
        graph: a bundled graph name or GraphML path.
        seed: training seed.
        steps: env-step budget.
        n_eval: number of held-out evaluation trips.
        eval_seed: seed of the evaluation trips (fixed across placements and seeds).
        run_dir: run directory (checkpoint/resume); None trains in memory.
        config: a full config (``placement``/``graph``/``seed``/``steps`` are overwritten).
        references: also evaluate the greedy and Dijkstra rows on the same trips.
        **overrides: config fields to change.

    Returns:
        ``{"placement", "graph", "seed", "agent": row, "agent_eps0.05": row, "greedy": row, "dijkstra": row}``
        (``agent``: greedy; ``agent_eps0.05``: 5 % random moves, the DQN evaluation protocol); a row has
        success_rate, dijkstra_match, path_ratio, path_ratio_median, spl, n_trips, env_steps, wall_s.

    Raises:
        GNNConfigError: a bad placement, override or count.
    """
    if n_eval < 1:
        raise GNNConfigError(f"n_eval must be >= 1, got {n_eval!r}")
    cfg = GNNHERConfig() if config is None else config
    for k, v in overrides.items():
        if not hasattr(cfg, k):
            raise GNNConfigError(f"unknown config field {k!r}")
        setattr(cfg, k, v)
    cfg.placement, cfg.graph, cfg.seed, cfg.steps = placement, graph, int(seed), int(steps)
    trainer = GNNHERTrainer(cfg, run_dir=run_dir)
    if trainer.env_steps < cfg.steps:
        trainer.train()
    trips = make_eval_trips(trainer.network, trainer.split, n_eval, seed=eval_seed)
    out: dict[str, Any] = {
        "placement": placement,
        "graph": graph,
        "seed": int(seed),
        "agent": evaluate_trainer(trainer, trips),
        "agent_eps0.05": evaluate_trainer(trainer, trips, epsilon=0.05),
    }
    if references:
        out.update(reference_rows(trainer.network, trips, horizon=cfg.horizon))
    out["_trainer"] = trainer
    return out
