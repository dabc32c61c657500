"""A prototype (not in the package): the goal-conditioned refinement with a coarse level between its fine rounds.

Nodes are grouped into ``coarse`` clusters by k-means on their planar positions; half of the ``refine`` fine rounds
run, their states are averaged per cluster, ``coarse_rounds`` rounds of message passing run over the cluster graph
(an edge where a move joins two clusters; features: the offset between cluster centres), each node adds its
cluster's state, and the other half of the fine rounds run. More reach per round (a cluster round spans several
moves) at half the fine rounds' cost. Probed with ``python probe_coarse.py STEPS hidden=32,...,coarse=64,coarse_rounds=8``.
"""
import numpy as np
import torch
from torch import nn

from precondrl.agents.metric_gnn import GoalRefinedMetricGNN


def clusters(pos: np.ndarray, k: int, iters: int = 30) -> np.ndarray:
    """Deterministic k-means on positions (farthest-point initialisation from node 0)."""
    centers = [0]
    d = np.linalg.norm(pos - pos[0], axis=1)
    for _ in range(k - 1):
        centers.append(int(d.argmax()))
        d = np.minimum(d, np.linalg.norm(pos - pos[centers[-1]], axis=1))
    c = pos[centers].copy()
    for _ in range(iters):
        lab = np.linalg.norm(pos[:, None] - c[None], axis=2).argmin(1)
        c = np.stack([pos[lab == j].mean(0) if np.any(lab == j) else c[j] for j in range(k)])
    return lab


class CoarseRefined(GoalRefinedMetricGNN):
    def __init__(self, hidden=32, iterations=6, embed=16, refine=4, lap_pe=0, coarse=64, coarse_rounds=8):
        super().__init__(hidden, iterations, embed, refine, lap_pe)
        self.k, self.coarse_rounds = int(coarse), int(coarse_rounds)
        h = self.hidden
        self.c_nodes = nn.Linear(h, 2 * h)
        self.c_edge = nn.Linear(3, h)
        self.c_upd = nn.Sequential(nn.Linear(3 * h, h), nn.ReLU(), nn.Linear(h, h))
        self.c_norm = nn.LayerNorm(h)
        self.c_down = nn.Linear(h, h)
        self._coarse = {}

    def _cgraph(self, graph):
        hit = self._coarse.get(id(graph))
        if hit is None:
            pos = graph.pos_km.numpy()
            lab = clusters(pos, self.k)
            nbr, mask = graph.nbr.numpy(), graph.mask.numpy()
            pairs = {(lab[u], lab[nbr[u, s]]) for u in range(graph.n_nodes) for s in np.flatnonzero(mask[u])
                     if lab[u] != lab[nbr[u, s]]}
            out = [[] for _ in range(self.k)]
            for a, b in sorted(pairs):
                out[a].append(b)
            dc = max(1, max(len(o) for o in out))
            cn = np.zeros((self.k, dc), dtype=np.int64)
            cm = np.zeros((self.k, dc), dtype=bool)
            cen = np.stack([pos[lab == j].mean(0) for j in range(self.k)])
            feat = np.zeros((self.k, dc, 3), dtype=np.float32)
            for a, o in enumerate(out):
                cn[a, :len(o)] = o
                cm[a, :len(o)] = True
                for i, b in enumerate(o):
                    dv = (cen[b] - cen[a]) / graph.span_km
                    feat[a, i] = [np.linalg.norm(dv) * 10, dv[0] * 10, dv[1] * 10]
            assign = np.zeros((self.k, graph.n_nodes), dtype=np.float32)
            assign[lab, np.arange(graph.n_nodes)] = 1.0
            assign /= assign.sum(1, keepdims=True)
            hit = self._coarse[id(graph)] = (torch.as_tensor(lab), torch.as_tensor(cn), torch.as_tensor(cm),
                                             torch.as_tensor(feat), torch.as_tensor(assign))
        return hit

    def node_values(self, graph, goals):
        g = graph.check_goals(goals)
        self.forward_count += g.numel()
        v0, at_goal, z, e, deg = self._refine_start(graph, g)
        b, h = g.numel(), self.hidden
        half = self.refine // 2
        for _ in range(half):
            z = self._refine_round(graph, z, e, deg)
        lab, cn, cm, cfeat, assign = self._cgraph(graph)
        zc = assign @ z  # (B, K, H) mean over members
        ce = self.c_edge(cfeat) + (~cm)[..., None].float() * -1e4
        cdeg = cm.sum(1).clamp(min=1)[None, :, None].float()
        cflat = cn.reshape(-1)
        for _ in range(self.coarse_rounds):
            ac = self.c_nodes(zc)
            near = ac[..., :h].index_select(1, cflat).view(b, self.k, -1, h)
            m = torch.relu(near + ac[..., None, h:] + ce)
            zc = self.c_norm(zc + self.c_upd(torch.cat([zc, m.amax(dim=2), m.sum(dim=2) / cdeg], dim=-1)))
        z = z + self.c_down(zc)[:, lab]
        for _ in range(self.refine - half):
            z = self._refine_round(graph, z, e, deg)
        v = v0 - self.z_out(z).squeeze(-1)
        return v.masked_fill(at_goal, 0.0)
