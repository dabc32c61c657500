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


def distances_to(g, goals) -> np.ndarray:
    """(G, N) shortest route lengths (cost units) from every node to each goal; inf where none."""
    nbr, mask, cost = g.nbr.numpy(), g.mask.numpy(), g.cost.numpy()
    rev = nx.DiGraph()
    for u in range(g.n_nodes):
        for k in np.flatnonzero(mask[u]):
            rev.add_edge(int(nbr[u, k]), u, w=float(cost[u, k]))
    out = np.full((len(goals), g.n_nodes), np.inf)
    for i, goal in enumerate(goals):
        for u, d in nx.single_source_dijkstra_path_length(rev, int(goal), weight="w").items():
            out[i, u] = d
    return out


def greedy_walk(g, q_goal: np.ndarray, goal: int, moves: int = 200) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Greedy moves on one goal's Q table ``(N, D)``: each node's best slot, its next node, and where every start
    ends after ``moves`` greedy moves (all starts walk at once; the goal is absorbing)."""
    nbr, mask = g.nbr.numpy(), g.mask.numpy()
    best = np.where(mask, q_goal, -np.inf).argmax(1)
    nxt = nbr[np.arange(g.n_nodes), best]
    cur = np.arange(g.n_nodes)
    for _ in range(moves):
        cur = np.where(cur == goal, goal, nxt[cur])
    return best, nxt, cur


def greedy_scores(model, g, goals) -> dict[str, float]:
    """The share of nodes whose greedy move is on a shortest path, and of starts whose greedy walk reaches the goal."""
    cost = g.cost.numpy()
    n, dist = g.n_nodes, distances_to(g, goals)
    with torch.no_grad():
        q = model.q_values(g, torch.as_tensor(goals)).numpy()
    on_path, reach = [], []
    for i, goal in enumerate(goals):
        best, nxt, cur = greedy_walk(g, q[i], int(goal))
        others = np.arange(n) != goal
        on_path.append(float(np.mean((dist[i][nxt] + cost[np.arange(n), best] <= dist[i] + 1e-4)[others])))
        reach.append(float(np.mean((cur == goal)[others])))
    return {"greedy_move_on_a_shortest_path": round(float(np.mean(on_path)), 4),
            "greedy_leg_reaches_goal": round(float(np.mean(reach)), 4)}


def load_run(run: Path) -> tuple[GNNHERTrainer, np.ndarray, np.ndarray]:
    """A taxi run's trainer at its last checkpoint, with the held-out and training endpoints as node indices."""
    torch.set_num_threads(1)
    cfg = json.loads((run / "agent" / "config.json").read_text())
    tr = GNNHERTrainer(GNNHERConfig(**cfg), run_dir=run / "agent", resume=True)
    index = {node: i for i, node in enumerate(tr.network.nodes)}
    held = np.array(sorted(index[n] for n in tr.split.held_out))
    train = np.array(sorted(index[n] for n in tr.split.train))
    return tr, held, train


def main(run: Path, n_goals: int) -> dict[str, dict[str, float]]:
    tr, held, train = load_run(run)
    rng = np.random.default_rng(0)
    out = {}
    for name, pool in (("held_out_goals", held), ("training_goals", train)):
        goals = rng.choice(pool, min(n_goals, pool.size), replace=False)
        out[name] = {"goals": int(goals.size), **greedy_scores(tr.model, tr.graph, goals)}
    return out


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 100), indent=1))
