"""Where SV's episodes part from their baseline twins: the first override, and blocks on a grip.

Usage: python benchmarks/fetch/sv_divergence.py PAIRED_JSON [ZONE]   (ZONE default capture-w15)

PAIRED_JSON is ``sv_paired.py``'s output. For every episode whose outcome differs between the
baseline and SV under ZONE, one line: lost or gained, the episode index, the cube's final height (m;
0.025 is the floor), SV's first override (step, kind, cube relative to the gripper in cm, finger
opening in cm) and the steps where SV blocked a closing with the fingers on the cube (opening under
5.5 cm, cube within 7 cm). Writes nothing.
"""
import json
import sys
from typing import Any

import numpy as np
from sv_paired import ZONES  # this folder is on sys.path when the script runs

from precondrl.agents.goal_eval import actor_in_use
from precondrl.domains import fetch
from precondrl.experiments.runs import load_agent


def episode(agent: Any, env: Any, seed: int) -> tuple[list[tuple[np.ndarray, float, str | None]], float]:
    """Per step (cube - gripper, finger opening, SV's event kind) and the cube's final height."""
    obs, _ = env.reset(seed=seed)
    done, rows = False, []
    with actor_in_use(agent.model, True):
        while not done:
            a, _ = agent.model.predict(agent.obs_norm.normalize_obs(obs) if agent.obs_norm else obs, deterministic=True)
            o = obs["observation"]
            obs, _, term, trunc, info = env.step(a)
            ev = info.get("precond", {}).get("event")
            rows.append((o[6:9].copy(), float(o[9:11].sum()), None if ev is None else ev.kind))
            done = term or trunc
    return rows, float(obs["observation"][5])


paired = json.load(open(sys.argv[1]))
zone = sys.argv[2] if len(sys.argv) > 2 else "capture-w15"
for run, d in paired["runs"].items():
    agent, _ = load_agent(run, "sv")
    b, s = np.array(d["rows"]["baseline"]["success"]), np.array(d["rows"][zone]["success"])
    for k in np.flatnonzero(b != s):
        rows, z = episode(agent, fetch.make_env("sv", thresholds=ZONES[zone]), paired["eval_seed"] + int(k))
        first = next((t for t, r in enumerate(rows) if r[2] in ("blocked", "autofired")), None)
        on_grip = [t for t, (rel, width, kind) in enumerate(rows)
                   if kind == "blocked" and width < 0.055 and np.linalg.norm(rel) < 0.07]
        f = None if first is None else (first, rows[first][2], (rows[first][0] * 100).round(1).tolist(),
                                        round(rows[first][1] * 100, 1))
        print(run, "lost" if b[k] else "gained", int(k), f"final cube z {z:.3f}", "first override", f,
              "blocked on a grip at", on_grip, flush=True)
