"""What one TD step of a taxi GNN cell costs, and its parts (process CPU time, one thread).

Usage: python step_cost.py RUN [N]   e.g. RUNS/metric-g4/astoria-taxi/se-s0 10
Loads the run's checkpoint (greedy_reach.py's ``load_run``; a copy of the folder is safest) and
times N TD steps (then N with the target net's node states recomputed on every call, then N cached again),
the online forward, forward + backward, and (no gradients) the target forward with its parts:
the goal-independent node states and one refinement round.
"""

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "2026-12-24-taxi-lap-pe"))
from greedy_reach import load_run  # noqa: E402


def per_call(f: Callable[[], object], n: int) -> float:
    f()
    t = time.process_time()
    for _ in range(n):
        f()
    return round((time.process_time() - t) / n, 4)


def main(run: Path, n: int) -> dict[str, object]:
    tr, _, _ = load_run(run)
    cfg = tr.config
    batch = tr.replay.sample(tr.rng, cfg.goals_per_batch, her_ratio=cfg.her_ratio,
                             uniform_per_goal=cfg.uniform_per_goal, sweep=cfg.sweep)
    goals, graph, target = torch.as_tensor(batch.goals), tr.graph, tr.target
    out: dict[str, object] = {"run": str(run), "env_steps": tr.env_steps, "goals": len(batch.goals),
                              "transitions_per_goal": [len(x) for x in batch.node]}
    out["td_step_s"] = per_call(tr._td_update, n)
    if hasattr(target, "_message_passing"):  # the same step with the target's node states recomputed every call
        target._node_states = target._message_passing
        out["td_step_uncached_s"] = per_call(tr._td_update, n)
        del target._node_states
        out["td_step_again_s"] = per_call(tr._td_update, n)
    out["online_forward_s"] = per_call(lambda: tr.model.q_values(graph, goals), n)
    out["forward_backward_s"] = per_call(lambda: tr.model.q_values(graph, goals).sum().backward(), n)
    with torch.no_grad():
        out["target_forward_s"] = per_call(lambda: target.q_values(graph, goals), n)
        out["node_states_s"] = per_call(lambda: target._message_passing(graph), n)  # uncached
        if getattr(target, "refine", 0):
            _, _, z, e, deg = target._refine_start(graph, goals)
            out["refine_round_s"] = per_call(lambda: target._refine_round(graph, z, e, deg), n)
            out["refine_rounds"] = target.refine
    return out


if __name__ == "__main__":
    print(json.dumps(main(Path(sys.argv[1]), int(sys.argv[2]) if len(sys.argv) > 2 else 10), indent=1))
