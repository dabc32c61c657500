"""How well a trained taxi GNN's values route greedily, leg by leg, against the true shortest paths.

For goals drawn from the held-out endpoints (never a training goal) and from the training pool, it reports
the share of nodes whose greedy move (argmax of Q) lies on a shortest path to the goal, and the share of start
nodes from which greedy moves reach the goal within 200 moves (one leg; a trip is two legs). Diagnostic only:
the shortest paths are computed here, never shown to the net.
Usage: python greedy_reach.py RUN_DIR [GOALS_PER_SET]   (a run of precondrl train astoria-taxi)
"""

import json
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import torch

from precondrl.domains.astoria.gnn_config import GNNHERConfig
from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer


def main(run: Path, n_goals: int) -> dict[str, dict[str, float]]:
    torch.set_num_threads(1)
    cfg = json.loads((run / "agent" / "config.json").read_text())
    tr = GNNHERTrainer(GNNHERConfig(**cfg), run_dir=run / "agent", resume=True)
    g, net = tr.graph, tr.network
    index = {node: i for i, node in enumerate(net.nodes)}
    held = np.array(sorted(index[n] for n in tr.split.held_out))
    train = np.array(sorted(index[n] for n in tr.split.train))
    nbr, mask, cost = g.nbr.numpy(), g.mask.numpy(), g.cost.numpy()
    n = g.n_nodes
    rev = nx.DiGraph()
    for u in range(n):
        for k in np.flatnonzero(mask[u]):
            rev.add_edge(int(nbr[u, k]), u, w=float(cost[u, k]))
    rng = np.random.default_rng(0)
    out = {}
    for name, pool in (("held_out_goals", held), ("training_goals", train)):
        goals = rng.choice(pool, min(n_goals, pool.size), replace=False)
        with torch.no_grad():
            q = tr.model.q_values(g, torch.as_tensor(goals)).numpy()
        on_path, reach = [], []
        for i, goal in enumerate(goals):
            d = nx.single_source_dijkstra_path_length(rev, int(goal), weight="w")
            dist = np.array([d.get(u, np.inf) for u in range(n)])
            best = np.where(mask, q[i], -np.inf).argmax(1)
            nxt = nbr[np.arange(n), best]
            others = np.arange(n) != goal
            on_path.append(float(np.mean((dist[nxt] + cost[np.arange(n), best] <= dist + 1e-4)[others])))
            cur = np.arange(n)
            for _ in range(200):  # every start walks at once; the goal is absorbing
                cur = np.where(cur == goal, goal, nxt[cur])
            reach.append(float(np.mean((cur == goal)[others])))
        out[name] = {"goals": int(goals.size), "greedy_move_on_a_shortest_path": round(float(np.mean(on_path)), 4),
                     "greedy_leg_reaches_goal": round(float(np.mean(reach)), 4)}
    return out


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 100), indent=1))
