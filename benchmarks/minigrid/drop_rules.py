"""SV on a trained ObstructedMaze baseline under alternative ``drop_key`` rules, same fresh seeds.

Usage: python benchmarks/minigrid/drop_rules.py RUN_DIR [EPISODES] > RESULT.json

Why: the paper's SV auto-fires the unique legal structural action. On our baselines (100 %
success) every SV failure follows an auto-fired ``drop_key``: the key lands in the cell the policy
walks into next, the BN forbids picking it up again, and the policy pushes into it until the time
limit. Tightening the drop rule moves the auto-drop but also masks the policy's own drops. Rules:

* ``bn``: the domain's rule, ``carrying_key & door_opened & front_droppable``;
* ``ball_beside``: also the blue ball in one of the agent's two side cells (the drop cell is then
  beside the way to the ball, not on it);
* ``ball_beside_front``: also the ball in a side cell of the agent or of the front cell.

Each rule is run as SV (auto-fire, the BN mask handed to the policy) and as SV without auto-firing.
"""

import json
import sys

import gymnasium as gym
import numpy as np

from precondrl.core.bn import PreconditionBN, Predicate, State, StructuralAction
from precondrl.domains import obstructed_maze as om
from precondrl.experiments.runs import EVAL_SEED, load_agent, run_episodes
from precondrl.placements.wrappers import Verifier

# egocentric cells (column, row) of the 7x7 view that count as "beside" for each rule
RULES = {"bn": None, "ball_beside": [(2, 6), (4, 6)], "ball_beside_front": [(2, 6), (4, 6), (2, 5), (4, 5)]}


def rule_bn(cells: list[tuple[int, int]] | None) -> PreconditionBN:
    bn = om.make_bn()
    if cells is None:
        return bn

    def beside(patch: np.ndarray) -> np.ndarray:  # patch = image[2:5, 4:7, :2]
        hits = [(patch[..., x - 2, y - 4, 0] == om.BALL) & (patch[..., x - 2, y - 4, 1] == om.BLUE) for x, y in cells]
        return np.stack(hits, -1).any(-1)

    states = [*bn.states, State("patch", lambda o: o["image"][..., 2:5, 4:7, :2], doc="3x3 block, type and colour")]
    predicates = [*bn.predicates, Predicate("ball_beside", ("patch",), beside)]
    structural = [StructuralAction(s.name, s.action, f"{s.rule} & ball_beside" if s.name == "drop_key" else s.rule,
                                   serves=s.serves) for s in bn.structural]
    return PreconditionBN(name="obstructed-maze-1dlh-drop-variant", n_actions=bn.n_actions, states=states,
                          predicates=predicates, subgoals=list(bn.subgoals), structural=structural,
                          navigation=bn.navigation, noop_action=om.DONE, action_names=om.ACTION_NAMES,
                          memo_key=om._patch_key)


run, episodes = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 500
agent, config = load_agent(run, "sv")
out = {"run": run, "env_steps": agent.global_step, "episodes": episodes, "eval_seed": EVAL_SEED}
for name, cells in RULES.items():
    bn = rule_bn(cells)
    for placement, autofire in (("sv", True), ("sv_block", False)):
        def make(bn=bn, autofire=autofire) -> gym.Env:
            return om.FlatObservation(Verifier(gym.make(om.ENV_ID, max_steps=config["max_steps"]), bn, autofire=autofire))

        res = run_episodes(make, lambda o, m, u: agent.act(o, m, u=u), episodes, EVAL_SEED, t_max=576,
                           use_masks=True)
        out[f"{name}/{placement}"] = {k: res[k] for k in ("success_rate", "norm_return", "trace_counts")}
        print(name, placement, res["success_rate"], round(res["norm_return"], 4), res["trace_counts"],
              file=sys.stderr, flush=True)
print(json.dumps(out, indent=1))
