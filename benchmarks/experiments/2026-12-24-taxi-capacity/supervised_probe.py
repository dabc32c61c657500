"""Can a taxi value net's architecture represent greedy-consistent values at all? A supervised probe.

Fits ``q_values`` by regression onto the exact Q* (``-c(n, k) - d(nbr(n, k), g)``, shortest paths computed
here, for training-pool goals only) and then scores greedy routing as ``greedy_reach.py`` does, for held-out
and training goals. Diagnostic only: no policy is trained from it, and no result row uses it. If the
architecture routes well when fitted directly, what TD + HER lacks is optimisation or data, not capacity.
Usage: python supervised_probe.py STEPS KEY=VALUE ...   (GNNHERConfig fields, e.g. arch=metric lap_pe=16 embed=32)
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from precondrl.domains.astoria.gnn_config import GNNHERConfig
from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer

sys.path.insert(0, str(Path(__file__).parents[1] / "2026-12-24-taxi-lap-pe"))
from greedy_reach import distances_to, greedy_scores  # noqa: E402


def main(steps: int, options: dict) -> dict:
    torch.set_num_threads(1)
    tr = GNNHERTrainer(GNNHERConfig(placement="se", **options))
    g, net, model = tr.graph, tr.network, tr.model
    index = {node: i for i, node in enumerate(net.nodes)}
    train = np.array(sorted(index[v] for v in tr.split.train))
    held = np.array(sorted(index[v] for v in tr.split.held_out))
    d_train = distances_to(g, train)  # (T, N), cost units
    nbr, mask, cost = g.nbr, g.mask, g.cost
    q_star = -cost[None] - torch.as_tensor(d_train, dtype=torch.float32)[:, nbr]  # (T, N, D)
    rng = np.random.default_rng(0)
    opt = torch.optim.Adam(model.parameters(), lr=float(options.get("lr", 1e-3)))
    t0 = time.time()
    for _ in range(steps):
        pick = rng.choice(train.size, int(options.get("goals_per_batch", 32)), replace=False)
        q = model.q_values(g, torch.as_tensor(train[pick]))
        target = q_star[pick]
        ok = mask[None].expand_as(q) & torch.isfinite(target)
        loss = nn.functional.huber_loss(q[ok], target[ok])
        opt.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
    goals_h = rng.choice(held, min(100, held.size), replace=False)
    goals_t = rng.choice(train, 100, replace=False)
    return {"options": options, "steps": steps, "final_loss": round(float(loss.detach()), 4), "wall_s": round(time.time() - t0, 1),
            "held_out_goals": greedy_scores(model, g, goals_h), "training_goals": greedy_scores(model, g, goals_t)}


if __name__ == "__main__":
    opts = {}
    for kv in sys.argv[2:]:
        k, v = kv.split("=", 1)
        opts[k] = int(v) if v.lstrip("-").isdigit() else (float(v) if v.replace(".", "", 1).isdigit() else v)
    print(json.dumps(main(int(sys.argv[1]), opts), indent=1))
