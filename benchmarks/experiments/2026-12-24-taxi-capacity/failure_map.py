"""Where greedy routing on a trained taxi net fails: by how far the start is from the goal, and where it cycles.

For held-out goals, every start node walks greedily (argmax of Q) for 200 moves, as ``greedy_reach.py`` scores a
leg. A walk that does not reach the goal ends in a cycle (the moves are deterministic); this reports the share of
starts reaching the goal by the start's distance to the goal in moves (fewest moves), the distance of the cycles'
nodes to the goal, and, at those nodes, how far the net's values are off: ``V(n | g) - (-d(n, g))`` for the
cycle's nodes (a cycle needs values that rise along it) against all nodes. Diagnostic only: the shortest paths and
move counts are computed here, never shown to the net.
Usage: python failure_map.py RUN_DIR [GOALS]   (a run of precondrl train astoria-taxi; its last checkpoint)
"""

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "2026-12-24-taxi-lap-pe"))
from greedy_reach import distances_to, greedy_walk, load_run  # noqa: E402

BINS = (0, 8, 16, 24, 32, 48, 1000)  # moves to the goal: (0, 8], (8, 16], ...


def moves_to(into: list[list[int]], goal: int) -> np.ndarray:
    """(N,) the fewest moves from every node to ``goal`` (a breadth-first search on the reversed moves ``into``)."""
    hops = np.full(len(into), -1)
    hops[goal], frontier = 0, [goal]
    while frontier:
        nxt = []
        for v in frontier:
            for u in into[v]:
                if hops[u] < 0:
                    hops[u] = hops[v] + 1
                    nxt.append(u)
        frontier = nxt
    return hops


def failure_map(model, g, goals) -> dict:
    """The shares and value errors above for ``goals``."""
    nbr, mask = g.nbr.numpy(), g.mask.numpy()
    n = g.n_nodes
    into: list[list[int]] = [[] for _ in range(n)]  # the sources of the moves into each node
    for u in range(n):
        for k in np.flatnonzero(mask[u]):
            into[int(nbr[u, k])].append(u)
    dist = distances_to(g, goals)
    with torch.no_grad():
        q = model.q_values(g, torch.as_tensor(goals)).numpy()
        v = model.node_values(g, torch.as_tensor(goals)).numpy()
    reached = {b: [0, 0] for b in BINS[1:]}
    trap_hops, trap_err, all_err = [], [], []
    for i, goal in enumerate(goals):
        hops = moves_to(into, int(goal))
        _, nxt, cur = greedy_walk(g, q[i], int(goal))
        ok = np.isfinite(dist[i]) & (np.arange(n) != goal)
        for lo, hi in zip(BINS[:-1], BINS[1:], strict=False):
            sel = ok & (hops > lo) & (hops <= hi)
            reached[hi][0] += int((cur[sel] == goal).sum())
            reached[hi][1] += int(sel.sum())
        traps = np.unique(cur[ok & (cur != goal)])  # one node of each cycle's orbit after 200 moves
        cyc = set()
        for t in traps:  # the whole cycle through t
            u = int(t)
            while u not in cyc:
                cyc.add(u)
                u = int(nxt[u])
        cyc_nodes = np.array(sorted(cyc), dtype=int)
        err = v[i] + dist[i]  # V - (-d): > 0 where the net is too optimistic
        all_err.append(err[ok])
        if cyc_nodes.size:
            trap_hops.append(hops[cyc_nodes])
            trap_err.append(err[cyc_nodes])
    th = np.concatenate(trap_hops) if trap_hops else np.zeros(0)
    te = np.concatenate(trap_err) if trap_err else np.zeros(0)
    ae = np.concatenate(all_err)
    return {
        "goals": len(goals),
        "leg_reaches_goal_by_moves_to_goal": {f"({lo}, {hi}]": {"starts": reached[hi][1],
                                                               "reached": round(reached[hi][0] / max(1, reached[hi][1]), 4)}
                                              for lo, hi in zip(BINS[:-1], BINS[1:], strict=False)},
        "cycle_nodes": int(th.size),
        "cycle_nodes_moves_to_goal_quartiles": [float(x) for x in np.percentile(th, [25, 50, 75])] if th.size else [],
        "cycle_nodes_within_8_moves": round(float(np.mean(th <= 8)), 4) if th.size else None,
        "value_error_abs_median_cycle_nodes": round(float(np.median(np.abs(te))), 3) if te.size else None,
        "value_error_abs_median_all_nodes": round(float(np.median(np.abs(ae))), 3),
    }


def main(run: Path, n_goals: int) -> dict:
    tr, held, _ = load_run(run)
    goals = np.random.default_rng(0).choice(held, min(n_goals, held.size), replace=False)
    return {"run": str(run), "env_steps": tr.env_steps, **failure_map(tr.model, tr.graph, goals)}


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 100), indent=1))
