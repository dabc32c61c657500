"""SV variants on a trained ObstructedMaze baseline, all on the same fresh seeds.

Usage: python benchmarks/sv_variants.py RUN_DIR [EPISODES]

Two choices define an SV on a single-action env:
  * when it auto-fires: on every step where the unique legal candidate exists and the policy proposes
    no structural action (``always``, the paper's SV), only in place of a blocked structural proposal
    (``on_block``), or never (``never``, blocking only);
  * what replaces a blocked proposal: the BN's no-op (``noop``, the paper's "set a_struct to empty")
    or the policy's own best legal action (``mask``: the BN mask is handed to the policy, so nothing
    is ever blocked and ``on_block`` equals ``never``).
The baseline itself (no verifier) is run on the same seeds for reference.
"""

import json
import sys

import gymnasium as gym

from precondrl.domains import obstructed_maze as om
from precondrl.experiments.runs import EVAL_SEED, load_agent, run_episodes
from precondrl.placements.wrappers import Observer, Verifier

run, episodes = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 300
agent, config = load_agent(run, "sv")
bn = om.make_bn()
out = {"run": run, "env_steps": agent.global_step, "episodes": episodes, "eval_seed": EVAL_SEED}
variants = [("baseline", None, False), ("sv_always_mask", True, True), ("sv_always_noop", True, False),
            ("sv_on_block_noop", "on_block", False), ("sv_never_mask", False, True), ("sv_never_noop", False, False)]
for name, autofire, use_masks in variants:
    def make(autofire=autofire) -> gym.Env:
        env = gym.make(om.ENV_ID, max_steps=config["max_steps"])
        wrapped = Observer(env, bn) if autofire is None else Verifier(env, bn, autofire=autofire)
        return om.FlatObservation(wrapped)

    def policy(obs, masks, u):
        return agent.act(obs, masks, u=u)

    res = run_episodes(make, policy, episodes, EVAL_SEED, t_max=576, use_masks=use_masks)
    out[name] = {k: res[k] for k in ("success_rate", "norm_return", "trace_counts")}
    print(name, round(res["success_rate"], 4), round(res["norm_return"], 4), res["trace_counts"], flush=True)
print(json.dumps(out, indent=1))
