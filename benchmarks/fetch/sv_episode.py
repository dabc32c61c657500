"""One Fetch episode, step by step, under the baseline and under SV, on the same reset seed.

Usage: python benchmarks/fetch/sv_episode.py RUN_DIR RESET_SEED [ZONE]

ZONE names SV's grasp zone in ``sv_paired.ZONES`` (default capture-w15).

Per step: the cube relative to the gripper (cm, before the step), the finger opening (cm), the
cube's height (m), the policy's gripper value and SV's event (blocked / fired / autofired). Used to
read why SV loses an episode its baseline solves (``sv_paired.py`` lists them). Writes nothing.
"""
import sys

from episode import episode_steps  # this folder is on sys.path when the script runs
from sv_paired import ZONES

from precondrl.domains import fetch
from precondrl.experiments.runs import load_agent

run, seed, zone = sys.argv[1], int(sys.argv[2]), (sys.argv[3:] or ["capture-w15"])[0]
agent, _ = load_agent(run, "sv")
for name, env in (("baseline", fetch.make_env("baseline")), ("sv", fetch.make_env("sv", thresholds=ZONES[zone]))):
    print("==", name)
    for t, (obs, a, _, info) in enumerate(episode_steps(agent, env, seed)):
        o, ev = obs["observation"], info.get("precond", {}).get("event")
        print(f"{t:2d} cube-gripper {(o[6:9] * 100).round(1)} cm  fingers {o[9:11].sum() * 100:4.1f} cm  "
              f"cube z {o[5]:.3f}  policy gripper {a[3]:+.2f} {'' if ev is None else ev.kind}  "
              f"success {info.get('is_success')}")
