"""SV against its own baseline on Fetch, episode by episode, under candidate grasp zones.

Usage: python benchmarks/fetch/sv_paired.py EVAL_SEED EPISODES ZONES RUN_DIR... > paired.json

ZONES is a comma-separated list of named grasp zones (see ``ZONES``). For every baseline run the
baseline policy (deterministic, averaged actor) runs ``EPISODES`` episodes on the seeds
``EVAL_SEED + k``, first unwrapped (the BN only observes), then under SV with each zone's BN, on the
same seeds: the policy is deterministic, so every episode is paired with its baseline twin and
differs only where SV overrode the gripper. ``lost`` counts episodes the baseline solved and SV
did not, ``gained`` the converse. Zones are chosen on one seed set (EVAL_SEED 2000000) and reported
once on the held-out set the tables use (EVAL_SEED 1000000, ``precondrl eval``'s).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from typing import Any

import numpy as np

from precondrl.agents.sac_her import evaluate_success
from precondrl.domains import fetch
from precondrl.experiments.runs import load_agent

_DEFAULT = fetch.FetchThresholds()
ZONES: dict[str, fetch.FetchThresholds] = {
    "default": _DEFAULT,
    "wide": dataclasses.replace(_DEFAULT, tau_reach=0.04, tau_below=0.03, tau_above=0.02),
    # the offsets where closing from a standstill catches the cube (benchmarks/fetch/grasp_zone.py)
    "capture": dataclasses.replace(_DEFAULT, tau_reach=0.03, tau_below=0.02, tau_above=0.025),
}
# the same zones with a longer grasp window: a closing on a cube that must first be pushed along the
# finger axis takes up to about 15 steps to reach ``holding`` (the window ends it after ``window``)
ZONES.update({f"{k}-w15": dataclasses.replace(v, window=15) for k, v in list(ZONES.items())})
# the capture zone also entered ahead: where the gripper, moving on at its velocity, reaches it within LEAD steps
ZONES.update({f"capture-w15-lead{n}": dataclasses.replace(ZONES["capture-w15"], lead=n) for n in (3, 6)})
# ... where SV still closes on its own only inside the zone itself (grasp's fire_when): the ahead zone only lets
# the policy's own early closings pass
ZONES.update({f"capture-w15-lead{n}-inzone": dataclasses.replace(ZONES["capture-w15"], lead=n, autofire_ahead=False)
              for n in (2, 3, 6)})
# ... and SV lets the policy open the fingers on a held cube (a release is no structural action)
ZONES["capture-w15-release"] = dataclasses.replace(ZONES["capture-w15"], sv_release=True)
# ... SV never closes on its own on a cube already in the goal (grasp's fire_when ~block_at_goal), with and
# without the release: a cube the policy let go in the goal is not grasped again by SV
ZONES["capture-w15-atgoal"] = dataclasses.replace(ZONES["capture-w15"], autofire_at_goal=False)
ZONES["capture-w15-release-atgoal"] = dataclasses.replace(ZONES["capture-w15-release"], autofire_at_goal=False)


def main() -> None:
    eval_seed, episodes, zones, runs = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3].split(","), sys.argv[4:]
    out: dict[str, Any] = {"eval_seed": eval_seed, "episodes": episodes,
                           "zones": {z: dataclasses.asdict(ZONES[z]) for z in zones}, "runs": {}}
    for run in runs:
        agent, config = load_agent(run, "sv")
        rows: dict[str, Any] = {}
        base = evaluate_success(agent.model, lambda: fetch.make_env("baseline"), episodes, eval_seed,
                                obs_norm=agent.obs_norm)
        b = np.array(base["success"], dtype=bool)
        rows["baseline"] = {"success_rate": float(b.mean()), "success": b.astype(int).tolist()}
        for z in zones:
            res = evaluate_success(agent.model, lambda z=z: fetch.make_env("sv", thresholds=ZONES[z]), episodes,
                                   eval_seed, obs_norm=agent.obs_norm)
            s = np.array(res["success"], dtype=bool)
            rows[z] = {"success_rate": float(s.mean()), "lost": int((b & ~s).sum()), "gained": int((~b & s).sum()),
                       "trace_counts": res.get("trace_counts"), "success": s.astype(int).tolist()}
            print(run, z, {k: v for k, v in rows[z].items() if k != "success"}, file=sys.stderr, flush=True)
        out["runs"][run] = {"env_steps": int(getattr(agent, "global_step", 0) or 0), "rows": rows}
        print(run, "baseline", rows["baseline"]["success_rate"], file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
