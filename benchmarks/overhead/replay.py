"""Instruction-count overhead: run MODE (raw|se) for N steps of the replay protocol."""
import sys, json
import numpy as np
from precondrl.experiments.registry import get_domain
from precondrl.placements.wrappers import Enforcer
mode, n = sys.argv[1], int(sys.argv[2])
dom = get_domain("minigrid-om-1dlh")
plan = json.load(open("benchmarks/overhead/plan.json"))
acts, seeds, ends = plan["se_actions"][:n], plan["seeds"], set(plan["ends"])
env = Enforcer(dom.make_env("raw"), dom.make_bn()) if mode == "se" else dom.make_env("raw")
seq = acts if mode == "se" else plan["executed"][:n]
env.reset(seed=seeds[0]); k = 1
for i, a in enumerate(seq):
    _, _, te, tr, _ = env.step(a)
    if i in ends:
        env.reset(seed=seeds[k]); k += 1
