"""The street network with an agent's route beside the Dijkstra route (``precondrl plot astoria-taxi``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["plot_route"]


def plot_route(run_dir: Path, *, trip_index: int = 0, n_eval: int = 5000, eval_seed: int = 1, path: Path | None = None) -> Path:
    """Draw the street network with the agent's route beside Dijkstra's route for one held-out trip."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from precondrl.domains.astoria import dijkstra_trip_route, make_env, make_eval_trips, run_episode
    from precondrl.domains.astoria.gnn_config import GNNHERConfig
    from precondrl.domains.astoria.gnn_trainer import CONFIG, GNNHERTrainer

    cfg = GNNHERConfig(**json.loads((run_dir / CONFIG).read_text()))
    trainer = GNNHERTrainer(cfg, run_dir=run_dir, resume=True)
    net = trainer.network
    trips = make_eval_trips(net, trainer.split, n_eval, seed=eval_seed)
    trip = trips[trip_index % len(trips)]
    placement: Any = "se" if cfg.placement == "sl" else cfg.placement
    env = make_env(placement, graph=net, horizon=cfg.horizon, features=False)
    res = run_episode(env, trainer.policy, trip=trip)
    best = dijkstra_trip_route(net, trip)
    fig, axes = plt.subplots(1, 2, figsize=(12, 6), sharex=True, sharey=True)
    src, dst = net.edge_index()[0]
    for ax, route, title in (
        (axes[0], res.route, f"GNN+HER ({cfg.placement.upper()}): {res.length:.0f} m, success={res.success}"),
        (axes[1], tuple(best), f"Dijkstra: {net.route_length(best):.0f} m"),
    ):
        for a, b in zip(src, dst, strict=True):
            ax.plot([net.x[a], net.x[b]], [net.y[a], net.y[b]], color="0.8", lw=0.5, zorder=1)
        idx = [net.index(v) for v in route]
        ax.plot(net.x[idx], net.y[idx], color="tab:red", lw=2, zorder=2)
        ends = ((trip.source, "o", "source"), (trip.passenger, "s", "passenger"), (trip.destination, "*", "destination"))
        for node, mk, lab in ends:
            i = net.index(node)
            ax.scatter([net.x[i]], [net.y[i]], marker=mk, s=80, zorder=3, label=lab)
        ax.set_title(title, fontsize=9)
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    out = run_dir / "route.png" if path is None else path
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
