"""Replay an SL run's saved label stream through a fresh P_psi, uniform or class-balanced sampling.

Usage: python label_stream.py RUN_DIR > label-stream.json

RUN_DIR holds ``sl_learner.pt`` of a fire / no-fire learner (one label ring, the last 20,000 steps in the
order they were seen). A fresh head learns online from that stream as the learner does (a gradient
step every 10 labels, batches of 128 from the labels so far); printed: its probability of firing at
each step labelled "close the gripper: the rule holds" (fingers open at the cube) and at the first
steps labelled "keep holding", under uniform sampling and with half of every batch drawn from the
positive labels.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import torch
import torch.nn.functional as F

from precondrl.placements.learner import make_p_head

state = torch.load(f"{sys.argv[1]}/sl_learner.pt", weights_only=False)
X, Y = np.asarray(state["x"]), np.asarray(state["y"])
RULE = np.array([1, 1, 0, 0, 1, 0, 0, 0], np.float32)  # gripper_at_block, fingers_open, ~holding, reached
HOLD = np.array([1, 0, 1, 0, 1, 1, 0, 0], np.float32)  # gripper_at_block, holding, reached, grasped
torch.set_num_threads(1)


def stream(balanced: bool) -> dict[str, list[tuple[int, float]]]:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    head = make_p_head(X.shape[1], 1)
    opt = torch.optim.Adam(head.parameters(), lr=1e-3)
    seen: dict[str, list[tuple[int, float]]] = {"rule": [], "hold": []}
    for n in range(len(X)):
        for name, pattern in (("rule", RULE), ("hold", HOLD)):
            if Y[n] == 1 and (X[n] == pattern).all():
                with torch.no_grad():
                    p = float(torch.softmax(head(torch.from_numpy(X[n : n + 1])), -1)[0, 1])
                seen[name].append((n, round(p, 3)))
        m = n + 1
        if m % 10 or m < 128:
            continue
        pos = np.flatnonzero(Y[:m] == 1)
        if balanced and len(pos):
            idx = np.concatenate([rng.choice(pos, 64), rng.choice(np.flatnonzero(Y[:m] == 0), 64)])
        else:
            idx = rng.integers(m, size=128)
        loss = F.cross_entropy(head(torch.from_numpy(X[idx])), torch.from_numpy(Y[idx]))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return {"rule": seen["rule"], "hold_first_10": seen["hold"][:10]}


print(json.dumps({"labels": len(Y), "positive_share": round(float(Y.mean()), 4),
                  "uniform": stream(False), "balanced": stream(True)}, indent=1))
