"""Astoria taxi-routing benchmark: train the GNN + HER policy under SE / SV / SL and evaluate it.

Resumable: the run directory keeps ``config.json``, ``metrics.jsonl`` and ``checkpoint.pt``; rerunning
the same command continues from the checkpoint (a larger ``--steps`` extends the run) and finally
writes ``eval.json`` (the agent row on held-out trips plus the greedy and Dijkstra rows on the
same trips).

Usage::

    python benchmarks/astoria.py --placement se --seed 0 --steps 1000000 --out runs/astoria/se-s0
    python benchmarks/astoria.py --plot --out runs/astoria/se-s0            # route PNG from a trained run
    python benchmarks/astoria.py --placement se --graph astoria-zone7 --steps 100000 --out runs/astoria/z7-se-s0
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--placement", choices=["se", "sv", "sl"], default="se")
    p.add_argument("--graph", default="astoria", help="bundled graph name or GraphML path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--n-eval", type=int, default=5000)
    p.add_argument("--eval-seed", type=int, default=1)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--set", action="append", default=[], metavar="KEY=JSON", help="override a GNNHERConfig field")
    p.add_argument("--plot", action="store_true", help="write route.png from the run's checkpoint instead of training")
    p.add_argument("--trip-index", type=int, default=0, help="which held-out trip --plot draws")
    return p.parse_args(argv)


def _overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items:
        if "=" not in it:
            raise SystemExit(f"--set expects KEY=VALUE, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def plot_route(run_dir: Path, *, trip_index: int = 0, n_eval: int = 5000, eval_seed: int = 1, path: Path | None = None) -> Path:
    """Draw the street network with the agent's route beside Dijkstra's route for one held-out trip."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from precondrl.agents.gnn import CONFIG, GNNHERConfig, GNNHERTrainer
    from precondrl.domains.astoria import dijkstra_trip_route, make_env, make_eval_trips, run_episode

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


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    out = Path(args.out)
    if args.plot:
        print(plot_route(out, trip_index=args.trip_index, n_eval=args.n_eval, eval_seed=args.eval_seed))
        return 0
    from precondrl.domains.astoria.experiment import run_experiment

    res = run_experiment(
        args.placement,
        graph=args.graph,
        seed=args.seed,
        steps=args.steps,
        n_eval=args.n_eval,
        eval_seed=args.eval_seed,
        run_dir=out,
        threads=args.threads,
        **_overrides(args.set),
    )
    res.pop("_trainer", None)
    (out / "eval.json").write_text(json.dumps(res, indent=2, sort_keys=True))
    for k in ("agent", "agent_eps0.05", "greedy", "dijkstra"):
        r = res[k]
        print(f"{k:13s} success={r['success_rate']:.3f} dijkstra_match={r['dijkstra_match']:.3f} "
              f"path_ratio={r['path_ratio']:.3f} spl={r['spl']:.3f} n={r['n_trips']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
