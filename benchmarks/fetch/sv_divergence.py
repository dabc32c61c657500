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
from episode import episode_steps  # this folder is on sys.path when the script runs
from sv_paired import ZONES

from precondrl.domains import fetch
from precondrl.experiments.runs import load_agent


def episode(agent: Any, env: Any, seed: int) -> tuple[list[tuple[np.ndarray, float, str | None]], float]:
    """Per step (cube - gripper, finger opening, SV's event kind) and the cube's final height."""
    rows, final_z = [], float("nan")
    for obs, _, nxt, info in episode_steps(agent, env, seed):
        ev, o = info.get("precond", {}).get("event"), obs["observation"]
        rows.append((o[6:9].copy(), float(o[9:11].sum()), None if ev is None else ev.kind))
        final_z = float(nxt["observation"][5])
    return rows, final_z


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
