"""Run MODE (raw | se) for N steps of the recorded plan (see callgrind.sh): same actions, same resets."""

import json
import sys
from pathlib import Path

from precondrl.experiments.registry import get_domain
from precondrl.placements.wrappers import Enforcer

mode, n = sys.argv[1], int(sys.argv[2])
dom = get_domain("minigrid-om-1dlh")
plan = json.loads(Path(__file__).with_name("plan.json").read_text())
seeds, ends = plan["seeds"], set(plan["ends"])
if mode == "se":
    env, actions = Enforcer(dom.make_env("raw"), dom.make_bn()), plan["se_actions"][:n]
else:
    env, actions = dom.make_env("raw"), plan["executed"][:n]
env.reset(seed=seeds[0])
k = 1
for i, a in enumerate(actions):
    env.step(a)
    if i in ends:
        env.reset(seed=seeds[k])
        k += 1
