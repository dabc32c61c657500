"""torch.compile (inductor, CPU) on the refinement round alone: forward + backward of q_values, eager vs compiled.

Usage: python compile_round.py COPY_OF_RUN > compile-round-se-g4-100k.json   (one thread; step_cost.py's loading)
"""

import json
import sys
import time
from pathlib import Path

import torch
from step_cost import load_run, per_call


def main(run: Path, n: int = 20) -> dict[str, float]:
    tr, _, _ = load_run(run)
    cfg = tr.config
    batch = tr.replay.sample(tr.rng, cfg.goals_per_batch, her_ratio=cfg.her_ratio,
                             uniform_per_goal=cfg.uniform_per_goal, sweep=cfg.sweep)
    goals, graph, model = torch.as_tensor(batch.goals), tr.graph, tr.model

    def fwd_bwd() -> None:
        model.q_values(graph, goals).masked_fill(~graph.mask[None], 0.0).sum().backward()

    out = {"eager_fwd_bwd_s": per_call(fwd_bwd, n)}
    eager_round = model._refine_round
    t = time.time()
    model._refine_round = torch.compile(eager_round, dynamic=False, fullgraph=True)
    fwd_bwd()
    out["compile_s"] = round(time.time() - t, 1)
    out["compiled_round_fwd_bwd_s"] = per_call(fwd_bwd, n)
    with torch.no_grad():
        compiled_q = model.q_values(graph, goals)
    model._refine_round = eager_round
    out["eager_again_s"] = per_call(fwd_bwd, n)
    with torch.no_grad():
        q = model.q_values(graph, goals)
    finite = torch.isfinite(q)
    out["max_abs_diff"] = float((q[finite] - compiled_q[finite]).abs().max())
    return out


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]))))
