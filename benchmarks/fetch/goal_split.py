"""Success of a Fetch run split by goal height: goals on the table (reachable by pushing the cube)
against goals in the air (the cube must be grasped and lifted).

Usage: python benchmarks/fetch/goal_split.py RUN_DIR [EPISODES] [SEED] [PLACEMENT]

Evaluates RUN_DIR's latest checkpoint as `precondrl eval` does (deterministic, averaged actor,
seeds SEED..SEED+EPISODES-1, default 1,000,000 and 200; PLACEMENT: the run's own, or `sv` on a
baseline; the SL rows need their head and are not covered) and prints one JSON object; it
writes nothing into RUN_DIR. FetchPickAndPlace-v4
puts half its goals at the cube's resting height and the other half 0-45 cm above it; each
episode's goal depends only on its seed, so it is read back from a fresh env reset with that seed.
"""
import json
import sys

import gymnasium as gym
import numpy as np

from precondrl.agents.sac_her import evaluate_success
from precondrl.domains import fetch
from precondrl.experiments.registry import get_domain
from precondrl.experiments.runs import EVAL_SEED, load_agent

run = sys.argv[1]
episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 200
seed = int(sys.argv[3]) if len(sys.argv) > 3 else EVAL_SEED
placement = sys.argv[4] if len(sys.argv) > 4 else None
agent, config = load_agent(run, placement)
placement = placement or config["placement"]
if placement.startswith("sl"):
    sys.exit("goal_split.py covers baseline, sv and se rows; evaluate SL with `precondrl eval`")
dom = get_domain(config["env_id"])
kw = dom.env_kwargs(config.get("env_config"))
res = evaluate_success(agent.model, lambda: dom.make_env(placement, **kw), episodes, seed, obs_norm=agent.obs_norm)

raw = gym.make(fetch.ENV_ID)
lift = []
for k in range(episodes):
    obs, _ = raw.reset(seed=seed + k)
    lift.append(float(obs["desired_goal"][2] - raw.unwrapped.height_offset))
raw.close()
lift_a = np.array(lift)
succ = np.array(res["success"], dtype=bool)
bins = {"table (0 cm)": lift_a < 1e-6, "air 0-10 cm": (lift_a >= 1e-6) & (lift_a < 0.10),
        "air 10-25 cm": (lift_a >= 0.10) & (lift_a < 0.25), "air 25-45 cm": lift_a >= 0.25}
out = {"run": run, "placement": placement, "env_steps": int(agent.model.num_timesteps), "episodes": episodes,
       "eval_seed": seed, "success_rate": float(succ.mean()),
       "by_goal_height": {name: {"episodes": int(m.sum()), "success_rate": float(succ[m].mean()) if m.any() else None}
                          for name, m in bins.items()}}
print(json.dumps(out, indent=1))
