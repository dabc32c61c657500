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


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    out = Path(args.out)
    if args.plot:
        from precondrl.domains.astoria.plot import plot_route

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
