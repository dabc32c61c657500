"""How many steps does a baseline policy's grasp take, from the closing's start to ``holding``?

Usage: python benchmarks/fetch/grasp_duration.py RUN_DIR EVAL_SEED EPISODES > durations.json

Runs the baseline policy (deterministic, averaged actor) unwrapped but observed by the BN, on the
seeds ``EVAL_SEED + k``. A closing starts where the gripper slot turns to closing with the gripper
inside ``capture``'s grasp zone and the fingers open; its duration is the number of steps until the
BN's ``holding`` first holds (grasps that never reach it are counted apart). The slot gate's
``window`` must cover these durations, or SV's gate reopens the fingers on a grasp in progress.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from sv_paired import ZONES

from precondrl.domains import fetch
from precondrl.experiments.runs import load_agent


def main() -> None:
    run, eval_seed, episodes = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    agent, _ = load_agent(run, "sv")
    bn = fetch.make_bn(ZONES["capture"])
    durations, unfinished = [], 0
    with agent.model.averaged_actor():  # the averaged actor, as the evaluations use
        env = fetch.make_env("baseline")
        for k in range(episodes):
            obs, _ = env.reset(seed=eval_seed + k)
            start = None
            for t in range(50):
                o = agent.obs_norm.normalize_obs(obs) if agent.obs_norm is not None else obs
                a, _ = agent.model.predict(o, deterministic=True)
                v = bn.evaluate(obs).values()
                if start is None and a[3] < 0 and v["gripper_at_block"] and v["fingers_open"]:
                    start = t
                elif start is not None and v["holding"]:
                    durations.append(t - start)
                    break
                obs, *_ = env.step(a)
            else:
                unfinished += int(start is not None)
    d = np.array(durations)
    print(json.dumps({"run": run, "eval_seed": eval_seed, "episodes": episodes, "durations": d.tolist(),
                      "unfinished": unfinished,
                      "quantiles": {q: float(np.quantile(d, q / 100)) for q in (50, 90, 95, 100)} if len(d) else {}},
                     indent=0))


if __name__ == "__main__":
    main()
