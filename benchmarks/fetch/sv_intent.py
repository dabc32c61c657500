"""Pilot: a less intrusive SV on Fetch, against today's SV, on the same seeds.

Usage: python benchmarks/fetch/sv_intent.py BASELINE_RUN_DIR [EPISODES]

Today's ``CompoundVerifier`` sets the gripper from the slot gate on every step (close at full
speed while the gate allows it, open at full speed otherwise), whatever the policy asked. The
pilot variant changes the gripper only where the gate disagrees with the policy's intent:
closing while nothing allows it (blocked: open), or not closing while the gate fires (auto-fire:
close). Everywhere else the policy's own continuous value passes (Fetch's gripper action is a
finger-position delta, so a trained policy may close slowly or hold a width). It never closes on
nothing: a passed value is either a legal closing or not a closing. A third row runs today's SV
with a grasp zone twice as large (tau_reach 4 cm, tau_below 3 cm, tau_above 2 cm). Writes nothing
into the run.
"""

import dataclasses
import json
import sys
from typing import Any

import numpy as np

from precondrl.agents.sac_her import evaluate_success
from precondrl.domains import fetch
from precondrl.experiments.registry import get_domain
from precondrl.experiments.runs import EVAL_SEED, load_agent
from precondrl.placements.compound import CompoundVerifier


class IntentVerifier(CompoundVerifier):
    def to_env_action(self, action: Any, allowed: bool, reason: str) -> tuple[np.ndarray, str | None]:
        a, kind = super().to_env_action(action, allowed, reason)
        own = float(np.asarray(action)[self.slot.index])  # super() has checked its shape
        if self.slot.fires(own) == allowed:  # the policy already does what the gate wants: keep its value
            a[self.slot.index] = own
        return a, kind


run = sys.argv[1]
episodes = int(sys.argv[2]) if len(sys.argv) > 2 else 100
agent, config = load_agent(run, "sv")
th = get_domain(config["env_id"]).env_kwargs(config.get("env_config")).get("thresholds") or fetch.FetchThresholds()


def make(cls: type, t: Any) -> Any:  # fetch.make_env("sv") with the verifier class swapped
    return cls(fetch._CheckedLayout(fetch.make_env("raw")), fetch.make_bn(t), fetch.make_slot(t))


out = {"run": run, "episodes": episodes, "eval_seed": EVAL_SEED}
wide = dataclasses.replace(th, tau_reach=0.04, tau_below=0.03, tau_above=0.02)  # the grasp zone twice as large
for name, cls, t in (("sv", CompoundVerifier, th), ("sv_intent", IntentVerifier, th),
                     ("sv, grasp zone x2", CompoundVerifier, wide)):
    res = evaluate_success(agent.model, lambda cls=cls, t=t: make(cls, t), episodes, EVAL_SEED, obs_norm=agent.obs_norm)
    out[name] = {"success_rate": res["success_rate"], "trace_counts": res.get("trace_counts")}
    print(name, res["success_rate"], res.get("trace_counts"), file=sys.stderr, flush=True)
print(json.dumps(out, indent=1))
