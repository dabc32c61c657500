"""When should the verifier drop the key on its own? SV auto-fire conditions for ``drop_key``, paired.

Usage: python benchmarks/minigrid/autofire_triggers.py RUN_DIR [EPISODES [FIRST_SEED]] > triggers.json

The baseline's weights are run on the same episodes (``sv_paired.run``: per-episode draws, coupled
masked sampling) under the paper's SV (block + auto-fire, the policy redraws only what SV blocks)
with the default BN's legality, and one auto-fire condition for ``drop_key`` at a time:

* ``legal``: wherever the drop is legal (the paper's SV; ``make_bn(drop_autofire="legal")``);
* ``side``: the blue ball in a side cell of the agent (the BN's ``fire_when="ball_beside"``);
* ``near``: the ball beside the agent or beside the front cell (one step wider);
* ``never``: the verifier never drops the key on its own (every other action still auto-fires).

Each condition is applied by a gate that filters the drop out of the auto-fire candidates, so
the BN's own ``fire_when`` is not read here. Commit 1e5bccf (2026-12-18) chose ``side`` for the BN on the first
500 seeds of the 10M seed-0 baseline (``near`` was the only other condition tried before it).
"""

import json
import sys
from typing import Any

import numpy as np
from sv_paired import run

from precondrl.domains.obstructed_maze import BALL, BLUE, make_bn, make_env
from precondrl.experiments.runs import EVAL_SEED, load_agent
from precondrl.placements.gate import Gate

SIDES = ((2, 6), (4, 6))
NEAR = SIDES + ((2, 5), (4, 5), (3, 4))
CONDITIONS = {"legal": None, "side": SIDES, "near": NEAR, "never": ()}


class DropTriggerGate(Gate):
    """The verifier's gate, with ``drop_key`` auto-fired only with the blue ball in one of ``cells``."""

    def __init__(self, env: Any, cells: tuple[tuple[int, int], ...] | None) -> None:
        super().__init__(env.get_wrapper_attr("bn"), on_ambiguous="skip")
        self.env, self.cells = env, cells

    def candidates(self, ev: Any) -> tuple[int, ...]:
        cand = super().candidates(ev)
        if self.cells is None:
            return cand
        img = self.env.unwrapped.gen_obs()["image"]
        near = any(img[x, y, 0] == BALL and img[x, y, 1] == BLUE for x, y in self.cells)
        return tuple(i for i in cand if self.bn.structural[i].name != "drop_key" or near)


def main() -> None:
    run_dir = sys.argv[1]
    episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 500
    first = int(sys.argv[3]) if len(sys.argv) > 3 else EVAL_SEED
    agent, config = load_agent(run_dir, "sv")
    seeds = [first + k for k in range(episodes)]
    bn = make_bn(drop_autofire="legal")
    base = [run(agent, make_env("baseline", bn=bn), s, None) for s in seeds]
    out: dict[str, Any] = {"run": run_dir, "episodes": episodes, "first_seed": first,
                           "baseline_success": float(np.mean([b["success"] for b in base]))}
    for name, cells in CONDITIONS.items():
        env = make_env("sv", bn=bn)
        env.env._gate = DropTriggerGate(env, cells)  # FlatObservation -> Verifier
        env.env.memoize_decisions = False  # the gate reads the view, not only the BN's state
        rows = [run(agent, env, s, "verifier") for s in seeds]
        out[name] = {
            "success": float(np.mean([r["success"] for r in rows])),
            "norm_return": float(np.mean([r["success"] * (1 - 0.9 * r["length"] / 576) for r in rows])),
            "lost": sum(b["success"] and not r["success"] for b, r in zip(base, rows, strict=True)),
            "won": sum(r["success"] and not b["success"] for b, r in zip(base, rows, strict=True)),
        }
        print(name, out[name], file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
