"""Record the action plan for the instruction-count overhead check (see callgrind.sh).

SE runs a seeded random navigation sequence; the executed actions and episode ends are saved so
that the raw env can replay exactly the same trajectory.
"""

import json
import os
from pathlib import Path

import numpy as np

from precondrl.experiments.registry import get_domain
from precondrl.placements.wrappers import Enforcer

STEPS = 6000
dom = get_domain("minigrid-om-1dlh")
# BN=DROP_RULE:DROP_AUTOFIRE picks make_bn's options (e.g. local:legal, the BN before commit 1e5bccf)
bn_options = dict(zip(("drop_rule", "drop_autofire"), os.environ["BN"].split(":"), strict=True)) if os.environ.get("BN") else {}
se = Enforcer(dom.make_env("raw"), dom.make_bn(**bn_options))
nav = se.bn.navigation
actions = [int(a) for a in np.random.default_rng(0).integers(len(nav), size=STEPS)]
seeds = list(range(STEPS + 1))
se.reset(seed=seeds[0])
k, executed, ends = 1, [], []
for i, a in enumerate(actions):
    _, _, term, trunc, info = se.step(a)
    event = info["precond"]["event"]
    executed.append(event.executed_action if event is not None else nav[a])
    if term or trunc:
        ends.append(i)
        se.reset(seed=seeds[k])
        k += 1
out = Path(__file__).with_name("plan.json")
out.write_text(json.dumps({"se_actions": actions, "executed": executed, "ends": ends, "seeds": seeds}))
print(f"{len(ends)} episodes in {STEPS} steps -> {out}")
