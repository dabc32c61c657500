import json, numpy as np
from precondrl.experiments.registry import get_domain
from precondrl.placements.wrappers import Enforcer
dom = get_domain("minigrid-om-1dlh")
se = Enforcer(dom.make_env("raw"), dom.make_bn()); nav = se.bn.navigation
rng = np.random.default_rng(0); acts = [int(a) for a in rng.integers(3, size=6000)]
seeds = list(range(10000)); se.reset(seed=0); k=1; ex=[]; ends=[]
for i,a in enumerate(acts):
    _,_,te,tr,info = se.step(a); e=info["precond"]["event"]; ex.append(e.executed_action if e else nav[a])
    if te or tr: ends.append(i); se.reset(seed=seeds[k]); k+=1
json.dump({"se_actions": acts, "executed": ex, "ends": ends, "seeds": seeds}, open("benchmarks/overhead/plan.json","w"))
print(len(ends), "episodes")
