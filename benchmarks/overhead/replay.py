"""Run MODE (raw | se) for N steps of the recorded plan (see callgrind.sh): same actions, same resets.

With WARM=K (environment variable) both modes first run K random-navigation steps on other seeds
(SE with its BN, raw without), so the BN's memo has seen typical states: the steady state of a
long training run. The warm-up costs the same at N = 0 and N steps, so it cancels out.
"""

import json
import os
import sys
from pathlib import Path

import numpy as np

from precondrl.experiments.registry import get_domain
from precondrl.placements.wrappers import Enforcer

mode, n = sys.argv[1], int(sys.argv[2])
dom = get_domain("minigrid-om-1dlh")
# BN=DROP_RULE:DROP_AUTOFIRE picks make_bn's options (e.g. local:legal, the BN before commit 1e5bccf)
bn_options = dict(zip(("drop_rule", "drop_autofire"), os.environ["BN"].split(":"), strict=True)) if os.environ.get("BN") else {}
plan = json.loads(Path(__file__).with_name("plan.json").read_text())
seeds, ends = plan["seeds"], set(plan["ends"])
if mode == "se":
    env, actions = Enforcer(dom.make_env("raw"), dom.make_bn(**bn_options)), plan["se_actions"][:n]
else:
    env, actions = dom.make_env("raw"), plan["executed"][:n]
warm = int(os.environ.get("WARM", "0"))
if warm:
    rng, seed = np.random.default_rng(1), 100_000
    env.reset(seed=seed)
    for a in rng.integers(3, size=warm):
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            seed += 1
            env.reset(seed=seed)
env.reset(seed=seeds[0])
k = 1
for i, a in enumerate(actions):
    env.step(a)
    if i in ends:
        env.reset(seed=seeds[k])
        k += 1
