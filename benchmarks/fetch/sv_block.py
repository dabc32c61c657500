"""Pilot: SV blocking a closing with a no-op (slot 0: the fingers hold their width) instead of opening (+1).

Usage: python benchmarks/fetch/sv_block.py EVAL_SEED EPISODES RUN_DIR... > out.json   (per-run lines on stderr)

Fetch's gripper action is a finger-position delta, so 0 leaves the fingers where they are: the no-op
of the slot. Under capture-w15, on the same seeds as the baseline (paired as in ``sv_paired.py``):
``sv`` (the library's CompoundVerifier: the gate's value every step), ``sv_noop`` (a blocked closing
becomes 0), ``sv_noop_intent`` (the same, and the policy's own value passes wherever it already does
what the gate wants). Writes nothing into the run.
"""
import json
import sys

import numpy as np
from sv_paired import ZONES  # this folder is on sys.path when the script runs

from precondrl.agents.goal_eval import evaluate_success
from precondrl.domains import fetch
from precondrl.experiments.runs import load_agent
from precondrl.placements.compound import CompoundVerifier


class NoopVerifier(CompoundVerifier):
    intent = False

    def to_env_action(self, action, allowed, reason):
        a, kind = super().to_env_action(action, allowed, reason)
        own = float(np.asarray(action)[self.slot.index])
        if kind == "blocked":
            a[self.slot.index] = 0.0
        elif self.intent and self.slot.fires(own) == allowed:
            a[self.slot.index] = own
        return a, kind


class NoopIntent(NoopVerifier):
    intent = True


def make(cls, t):
    return cls(fetch._CheckedLayout(fetch.make_env("raw")), fetch.make_bn(t), fetch.make_slot(t))


eval_seed, episodes, runs = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
t = ZONES["capture-w15"]
out = {}
for run in runs:
    agent, _ = load_agent(run, "sv")
    rows = {}
    base = evaluate_success(agent.model, lambda: fetch.make_env("baseline"), episodes, eval_seed, obs_norm=agent.obs_norm)
    b = np.array(base["success"], bool)
    rows["baseline"] = float(b.mean())
    for name, cls in (("sv", CompoundVerifier), ("sv_noop", NoopVerifier), ("sv_noop_intent", NoopIntent)):
        res = evaluate_success(agent.model, lambda cls=cls: make(cls, t), episodes, eval_seed, obs_norm=agent.obs_norm)
        s = np.array(res["success"], bool)
        rows[name] = {"success": float(s.mean()), "lost": int((b & ~s).sum()), "gained": int((~b & s).sum()),
                      "lost_at": np.flatnonzero(b & ~s).tolist(), "counts": res["trace_counts"]}
        print(run, name, rows[name], file=sys.stderr, flush=True)
    out[run] = rows
print(json.dumps(out))
