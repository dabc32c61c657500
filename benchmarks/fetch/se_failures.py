"""What goes wrong in the episodes a Fetch SE (or SL) run fails: never grasped, dropped, or held but short of the goal.

Usage: python benchmarks/fetch/se_failures.py RUN_DIR [EPISODES] [EVAL_SEED] > failures.json

Runs the run's own placement env (its config's zone) on the evaluation seeds, deterministic with the
averaged actor, as ``precondrl eval`` does, and classifies every failed episode by the BN's
``holding`` along it: ``never_held``; ``dropped`` (holding ended and the cube was not back in the
fingers at the end; with the cube's height and its distance to the gripper when it was let go);
``held_short`` (held at the end, not within 5 cm of the goal). For each failure also the goal's
height above the table, the slot's firings (closings started), the steps with the gripper in the
grasp zone, the closest the gripper came to the cube and the cube's final height (below 0.4 m: off
the table). Writes nothing into the run.
"""
import json
import sys
from typing import Any

import numpy as np
from episode import episode_steps  # this folder is on sys.path when the script runs

from precondrl.experiments.registry import get_domain
from precondrl.experiments.runs import EVAL_SEED, load_agent

TABLE_Z = 0.425  # the cube's centre resting on the table (m)

run = sys.argv[1]
episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 100
seed0 = int(sys.argv[3]) if len(sys.argv) > 3 else EVAL_SEED
agent, config = load_agent(run)
dom = get_domain(config["env_id"])
env = dom.make_env(config["placement"], **dom.env_kwargs(config.get("env_config")))
out: dict[str, Any] = {"run": run, "episodes": episodes, "eval_seed": seed0, "failures": []}
successes = 0
for k in range(episodes):
    held, releases, firings, in_zone, closest = [], [], 0, 0, np.inf
    for _, _, obs, info in episode_steps(agent, env, seed0 + k):
        v = env.get_wrapper_attr("evaluation").values()
        o = obs["observation"]
        ev = info.get("precond", {}).get("event")
        firings += ev is not None and ev.kind in ("autofired", "fired")
        in_zone += bool(v["gripper_at_block"])
        closest = min(closest, float(np.linalg.norm(o[6:9])))
        if held and held[-1] and not v["holding"]:
            releases.append({"step": len(held), "cube_z": round(float(o[5]), 3),
                             "cube_gripper_cm": round(float(np.linalg.norm(o[6:9])) * 100, 1),
                             "fingers_cm": round(float(o[9:11].sum()) * 100, 1)})
        held.append(bool(v["holding"]))
    if info.get("is_success"):
        successes += 1
        continue
    kind = "never_held" if not any(held) else "held_short" if held[-1] else "dropped"
    goal, cube = obs["desired_goal"], obs["achieved_goal"]
    out["failures"].append({"episode": k, "kind": kind, "goal_height_cm": round((float(goal[2]) - TABLE_Z) * 100, 1),
                            "final_goal_distance_cm": round(float(np.linalg.norm(cube - goal)) * 100, 1),
                            "firings": firings, "steps_in_zone": in_zone,
                            "closest_cm": round(closest * 100, 1), "final_cube_z": round(float(cube[2]), 3),
                            "releases": releases})
    print(k, out["failures"][-1], file=sys.stderr, flush=True)
out["success_rate"] = successes / episodes
out["kinds"] = {k: sum(f["kind"] == k for f in out["failures"]) for k in ("never_held", "dropped", "held_short")}
print(json.dumps(out, indent=1))
