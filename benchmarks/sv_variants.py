"""SV variants on a trained ObstructedMaze baseline: auto-firing (the paper's SV) vs blocking only.

Usage: python benchmarks/sv_variants.py RUN_DIR [EPISODES]
Both variants hand the BN mask to the policy (a blocked proposal falls back to its best legal action)
and run on the same fresh seeds.
"""

import json
import sys

import gymnasium as gym
import torch

from precondrl.domains import obstructed_maze as om
from precondrl.experiments.runs import EVAL_SEED, load_agent, run_episodes
from precondrl.placements.wrappers import Verifier

run, episodes = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 300
agent, config = load_agent(run, "sv")
bn = om.make_bn()
out = {"run": run, "env_steps": agent.global_step, "episodes": episodes}
for name, autofire in (("sv_autofire", True), ("sv_block_only", False)):
    gen = torch.Generator().manual_seed(EVAL_SEED)

    def make(autofire: bool = autofire) -> gym.Env:
        return om.FlatObservation(Verifier(gym.make(om.ENV_ID, max_steps=config["max_steps"]), bn, autofire=autofire))

    def policy(obs, masks, gen: torch.Generator = gen):
        return agent.act(obs, masks, rng=gen)

    res = run_episodes(make, policy, episodes, EVAL_SEED, t_max=576, use_masks=True)
    out[name] = {k: res[k] for k in ("success_rate", "norm_return", "trace_counts")}
print(json.dumps(out, indent=1))
