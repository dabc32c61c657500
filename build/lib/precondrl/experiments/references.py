r"""Reference rows: what a variant's design gives for free, measured with no learning at all.

* Fetch ``p_controller_targets``: :class:`~precondrl.domains.fetch.ProportionalController`
  (``a = clip(10 (desired_goal - achieved_goal), -1, 1)``) on ``make_env("se_targets")``, whose goal
  dict hands the policy g*'s target and the gripper. Three evaluation seeds of ``episodes`` fresh
  episodes each: seed ``s`` resets episode ``k`` with ``EVAL_SEED + s * episodes + k``, so seed 0
  runs exactly the episodes every Fetch evaluation runs (``precondrl eval``: ``EVAL_SEED + k``) and
  seeds 1 and 2 the next disjoint blocks (the controller is deterministic: the same episodes would
  give the same number three times).
* taxi ``vin_untrained`` / ``vin_lengths``: :func:`~precondrl.domains.astoria.baselines.vin_reference_policy`
  (GoalVIN with its initial costs, or with its costs set to the edge lengths) under SE, on the very
  held-out trips the greedy and Dijkstra rows of a taxi run were evaluated on (rebuilt from that
  run's ``config.json`` and ``eval_greedy.json``; the greedy row is recomputed on them and must
  equal the run's). ``vin_untrained`` is given for the initialisation seeds of the runs (0, 1, 2);
  ``vin_lengths`` learns nothing and depends on no seed, so it has one. Both use the run's GoalVIN
  settings (Astoria: 80 backups, from the straight-line start ``V_0``): two Astoria goals need 97
  and 110 backups to reach the fixed point, so ``vin_lengths`` misses 5 of the 5000 held-out
  trips; every trip it completes takes a shortest route.

Each reference is written as a result folder ``<results>/<ENV>/<method>-s<seed>/`` holding
``eval_<method>.json`` (the fields of ``precondrl eval``'s files, plus the ``command`` that made it)
and ``meta.json`` (commit, versions), so ``precondrl table`` and ``precondrl report`` read it like
any evaluated run and nothing is computed when a table is printed. Make them with::

    python -m precondrl.experiments.references fetch-pick-place --results benchmarks/results
    python -m precondrl.experiments.references astoria-taxi --results benchmarks/results \
        --from-run benchmarks/results/astoria-taxi/se_vin-s0
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.core.errors import PrecondError

__all__ = ["FETCH_REFERENCE", "TAXI_REFERENCES", "evaluate_p_controller", "main", "p_controller_row", "taxi_trip_spec",
           "evaluate_vin_references", "write_fetch_reference", "write_results", "write_taxi_references"]

FETCH_ENV = "fetch-pick-place"
TAXI_ENV = "astoria-taxi"
FETCH_REFERENCE = "p_controller_targets"
TAXI_REFERENCES = ("vin_untrained", "vin_lengths")
DEFAULT_SEEDS = (0, 1, 2)


def _command(argv: Sequence[str] | None) -> str:
    args = list(sys.argv[1:] if argv is None else argv)
    return shlex.join(["python", "-m", "precondrl.experiments.references", *args])


def evaluate_p_controller(episodes: int = 100, seed: int = 0, *, eval_seed: int | None = None, gain: float = 10.0,
                          placement: str = "se_targets") -> dict[str, Any]:
    """The proportional controller on ``episodes`` fresh Fetch episodes of one evaluation seed.

    Episode ``k`` is reset with ``eval_seed + seed * episodes + k``. Success is the env's
    ``is_success`` at the last step (0.05 m); ``success_2cm`` the share of episodes whose final
    cube-goal distance (:func:`~precondrl.domains.fetch.cube_goal_distance`) is below
    :data:`~precondrl.domains.fetch.SUCCESS_2CM`, the paper's threshold.

    Args:
        episodes: episodes of this seed (>= 1).
        seed: the evaluation seed (>= 0), which picks the block of reset seeds.
        eval_seed: first reset seed (default :data:`precondrl.experiments.runs.EVAL_SEED`).
        gain: the controller's gain.
        placement: the env it acts on (``se_targets``; ``se`` shows it fails without g*'s targets).

    Returns:
        an ``eval_*.json``-like dict: ``success_rate``, ``success_2cm``, ``success`` and
        ``final_distance`` per episode, ``trace_counts``, ``episodes``, ``seed``, ``eval_seed``.

    Raises:
        PrecondError: ``episodes`` < 1, ``seed`` < 0, or a placement whose action is not the 3-D motion.
    """
    from precondrl.domains.fetch import SUCCESS_2CM, ProportionalController, cube_goal_distance, make_env
    from precondrl.experiments.runs import EVAL_SEED

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise PrecondError(f"episodes must be a whole number >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise PrecondError(f"seed must be a whole number >= 0, got {seed!r}")
    first = EVAL_SEED if eval_seed is None else int(eval_seed)
    env = make_env(placement)  # type: ignore[arg-type]
    if env.action_space.shape != (3,):
        raise PrecondError(f"the proportional controller outputs a 3-D motion; make_env({placement!r}) takes "
                           f"{env.action_space}: use se_targets or se")
    ctl = ProportionalController(gain)
    t0 = time.perf_counter()
    success: list[int] = []
    dist: list[float] = []
    counts: dict[str, int] = {}
    for k in range(episodes):
        obs, _ = env.reset(seed=first + seed * episodes + k)
        done = False
        info: dict[str, Any] = {}
        while not done:
            obs, _, term, trunc, info = env.step(ctl(obs))
            done = bool(term or trunc)
        success.append(int(info.get("is_success", 0.0)))
        dist.append(cube_goal_distance(env))
        for key, v in info.get("precond", {}).get("episode", {}).items():
            counts[key] = counts.get(key, 0) + int(v)
    env.close()
    return {"success_rate": float(np.mean(success)), "success_2cm": float(np.mean(np.array(dist) < SUCCESS_2CM)),
            "episodes": episodes, "success": success, "final_distance": [round(d, 6) for d in dist],
            "trace_counts": counts, "seed": seed, "eval_seed": first + seed * episodes, "env_placement": placement,
            "gain": gain, "wall_s": round(time.perf_counter() - t0, 1)}


def p_controller_row(episodes: int = 100, seeds: Sequence[int] = DEFAULT_SEEDS, **kw: Any) -> dict[str, Any]:
    """The ``p_controller_targets`` reference row: success and success at 2 cm over ``seeds``.

    Returns:
        ``{"method", "setting", "success_mean", "success_std", "success_2cm", "success_runs",
        "success_2cm_runs", "seeds", "episodes_per_seed"}`` (std over seeds, ddof 1).
    """
    res = [evaluate_p_controller(episodes, int(s), **kw) for s in seeds]
    succ = np.array([r["success_rate"] for r in res])
    two = np.array([r["success_2cm"] for r in res])
    return {"method": FETCH_REFERENCE, "setting": "reference", "success_mean": float(succ.mean()),
            "success_std": float(succ.std(ddof=1)) if len(succ) > 1 else 0.0, "success_2cm": float(two.mean()),
            "success_runs": succ.tolist(), "success_2cm_runs": two.tolist(), "seeds": [int(s) for s in seeds],
            "episodes_per_seed": episodes}


def _head_commit() -> str | None:
    """The checkout's HEAD commit, read from ``.git`` (no git process, so no index lock is taken)."""
    here = Path(__file__).resolve()
    git = next((p / ".git" for p in here.parents if (p / ".git").is_dir()), None)
    if git is None:
        return None
    try:
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head or None
        ref = head[5:]
        if (git / ref).is_file():
            return (git / ref).read_text().strip() or None
        packed = git / "packed-refs"
        for line in packed.read_text().splitlines() if packed.is_file() else []:
            parts = line.split()
            if len(parts) == 2 and parts[1] == ref:
                return parts[0]
    except OSError:
        return None
    return None


def _meta() -> dict[str, Any]:
    from precondrl.experiments.runs import _versions

    return {"sessions": [{"git_commit": _head_commit(), "versions": _versions(), "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                          "reference": True, "note": "git_commit is HEAD as read from .git; the working tree may have "
                                                     "held uncommitted changes"}], "finished": True}


def write_results(results_dir: str | Path, env_id: str, method: str, results: Sequence[dict[str, Any]],
                  command: str) -> list[Path]:
    """Write each seed's result as ``<results_dir>/<env_id>/<method>-s<seed>/eval_<method>.json`` (+ ``meta.json``).

    The fields every evaluation file has are filled in (``placement`` = ``method``, ``env_steps`` 0,
    ``norm_return`` None, ``reference`` True, ``command``).
    """
    out = []
    meta = _meta()
    for res in results:
        d = Path(results_dir) / env_id / f"{method}-s{int(res['seed'])}"
        d.mkdir(parents=True, exist_ok=True)
        row = {"norm_return": None, "trace_counts": {}, **res, "placement": method, "run_placement": None,
               "env_id": env_id, "env_steps": 0, "reference": True, "command": command}
        path = d / f"eval_{method}.json"
        path.write_text(json.dumps(row, indent=1) + "\n")
        (d / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
        out.append(path)
    return out


def write_fetch_reference(results_dirs: Sequence[str | Path], episodes: int = 100, seeds: Sequence[int] = DEFAULT_SEEDS,
                          command: str = "") -> list[Path]:
    """Evaluate ``p_controller_targets`` on ``seeds`` once and write its result folders.

    They go under every folder of ``results_dirs`` (see the module docstring).
    """
    res = [evaluate_p_controller(episodes, int(s)) for s in seeds]
    return [p for d in results_dirs for p in write_results(d, FETCH_ENV, FETCH_REFERENCE, res, command)]


def taxi_trip_spec(run_dir: str | Path | None = None) -> dict[str, Any]:
    """What fixes a taxi run's held-out trips and its GoalVIN: from ``run_dir`` or the defaults.

    Reads ``config.json`` (``agent_config``: graph, held_out_fraction, split_seed, horizon,
    cost_unit and, for ``arch="vin"``, hidden, iterations, vin_backup) and ``eval_greedy.json``
    (``eval_seed``, ``episodes``, and its row, kept as ``greedy`` to check the trips against).

    Raises:
        PrecondError: ``run_dir`` has no ``config.json``.
    """
    from precondrl.experiments.runs import EVAL_SEED

    spec: dict[str, Any] = {"graph": "astoria", "held_out_fraction": 0.2, "split_seed": 0, "horizon": 200,
                            "cost_unit": 100.0, "hidden": 32, "iterations": 80, "vin_backup": "gather",
                            "eval_seed": EVAL_SEED, "episodes": 5000, "greedy": None, "from_run": None}
    if run_dir is None:
        return spec
    run = Path(run_dir)
    cfg_path = run / "config.json"
    if not cfg_path.is_file():
        raise PrecondError(f"{str(run)!r} holds no config.json: pass a taxi run directory to --from-run")
    cfg = json.loads(cfg_path.read_text())
    agent = cfg.get("agent_config") or {}
    keys = ("graph", "held_out_fraction", "split_seed", "horizon", "cost_unit")
    spec.update({k: agent[k] for k in keys if k in agent})
    if agent.get("arch") == "vin":
        spec.update({k: agent[src] for k, src in (("hidden", "hidden"), ("iterations", "iterations"),
                                                  ("vin_backup", "vin_backup")) if src in agent})
    greedy = run / "eval_greedy.json"
    if greedy.is_file():
        g = json.loads(greedy.read_text())
        spec.update(eval_seed=int(g["eval_seed"]), episodes=int(g["episodes"]), greedy=g)
    spec["from_run"] = str(run)
    return spec


def evaluate_vin_references(spec: dict[str, Any], seeds: Sequence[int] = DEFAULT_SEEDS,
                            ) -> dict[str, list[dict[str, Any]]]:
    """``vin_untrained`` (one result per seed) and ``vin_lengths`` (one) on the trips of ``spec``.

    Raises:
        PrecondError: the greedy row recomputed on the rebuilt trips differs from the run's
            ``eval_greedy.json`` (the trips are not the ones the run was evaluated on).
    """
    from precondrl.domains.astoria import load_network, make_eval_trips, split_nodes
    from precondrl.domains.astoria.baselines import GreedyPolicy, vin_reference_policy
    from precondrl.domains.astoria.experiment import evaluate_policy

    net = load_network(spec["graph"])
    split = split_nodes(net, held_out_fraction=spec["held_out_fraction"], seed=spec["split_seed"])
    trips = make_eval_trips(net, split, spec["episodes"], seed=spec["eval_seed"])
    horizon = int(spec["horizon"])
    if spec.get("greedy") is not None:
        got = evaluate_policy(net, GreedyPolicy(net), trips, placement="se", horizon=horizon)
        want = spec["greedy"]
        bad = {k: (got[k], want[k]) for k in ("success_rate", "path_ratio", "spl") if not np.isclose(got[k], want[k])}
        if bad:
            raise PrecondError(f"the greedy row on the rebuilt trips differs from {spec['from_run']}/eval_greedy.json "
                               f"(ours, the run's): {bad}; the trips are not the run's")
    goals = sorted({net.index(t.passenger) for t in trips} | {net.index(t.destination) for t in trips})
    vin_kw = {"hidden": int(spec["hidden"]), "iterations": int(spec["iterations"]), "backup": spec["vin_backup"],
              "cost_unit": float(spec["cost_unit"])}

    def one(costs: Any, seed: int) -> dict[str, Any]:
        t0 = time.perf_counter()
        pol = vin_reference_policy(net, costs, seed=seed, **vin_kw)
        pol.precompute(goals)
        row = evaluate_policy(net, pol, trips, placement="se", horizon=horizon)
        return {**row, "seed": seed, "eval_seed": spec["eval_seed"], "episodes": row["n_trips"],
                "trace_counts": {"illegal": 0}, "policy": "vin", "vin": {"costs": costs, **vin_kw},
                "trips_from": spec["from_run"], "wall_s": round(time.perf_counter() - t0, 1)}

    return {"vin_untrained": [one("untrained", int(s)) for s in seeds], "vin_lengths": [one("lengths", 0)]}


def write_taxi_references(results_dirs: Sequence[str | Path], run_dir: str | Path | None = None,
                          seeds: Sequence[int] = DEFAULT_SEEDS, command: str = "") -> list[Path]:
    """Evaluate the two GoalVIN references once and write them under every folder of ``results_dirs``."""
    res = evaluate_vin_references(taxi_trip_spec(run_dir), seeds)
    return [p for d in results_dirs for name, rows in res.items() for p in write_results(d, TAXI_ENV, name, rows, command)]


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m precondrl.experiments.references ENV --results DIR [...]``: write ENV's reference rows."""
    ap = argparse.ArgumentParser(prog="python -m precondrl.experiments.references", description=__doc__.split("\n")[0])
    ap.add_argument("env", choices=(FETCH_ENV, TAXI_ENV))
    ap.add_argument("--results", action="append", required=True, metavar="DIR",
                    help="results folder (DIR/ENV/<method>-s<seed>/ is written); repeatable")
    ap.add_argument("--episodes", type=int, default=100, help="fetch-pick-place: episodes per seed (default 100)")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    ap.add_argument("--from-run", default=None, help="astoria-taxi: the run whose held-out trips are used")
    a = ap.parse_args(argv)
    command = _command(argv)
    try:
        if a.env == FETCH_ENV:
            paths = write_fetch_reference(a.results, a.episodes, a.seeds, command)
        else:
            paths = write_taxi_references(a.results, a.from_run, a.seeds, command)
    except PrecondError as err:
        print(f"precondrl: error: {err}", file=sys.stderr)
        return 2
    for p in paths:
        r = json.loads(p.read_text())
        extra = f", 2 cm {100 * r['success_2cm']:.1f} %" if "success_2cm" in r else ""
        print(f"{p}: success {100 * r['success_rate']:.1f} %{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
