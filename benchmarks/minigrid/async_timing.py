"""Sequential vs async PPO+RND rollouts on ObstructedMaze, side by side in one process.

Usage: python benchmarks/minigrid/async_timing.py [PLACEMENT] [UPDATES]   (default: baseline 15)

Prints the raw env's steps/s before and after, and for each schedule (twice, alternating) the
training steps/s, the learner's mean wait for the rollout and its mean update time.
"""

import sys
import time

import numpy as np

from precondrl.agents.ppo_rnd import PPORND, PPORNDConfig
from precondrl.domains import obstructed_maze as om
from precondrl.experiments.runs import raw_env_rate

placement = sys.argv[1] if len(sys.argv) > 1 else "baseline"
updates = int(sys.argv[2]) if len(sys.argv) > 2 else 15
print("raw env steps/s", raw_env_rate("minigrid-om-1dlh"), flush=True)
for async_rollout in (False, True, False, True):
    cfg = PPORNDConfig(total_steps=2048 * updates, seed=0, async_rollout=async_rollout)
    agent = PPORND(lambda: om.make_env(placement), cfg)
    t = time.perf_counter()
    rows = agent.learn()
    print(f"async_rollout={async_rollout}: {rows[-1]['sps']:.0f} steps/s, wall {time.perf_counter() - t:.1f} s, "
          f"rollout wait {np.mean([r['rollout_s'] for r in rows[2:]]):.3f} s, "
          f"update {np.mean([r['update_s'] for r in rows[2:]]):.3f} s", flush=True)
print("raw env steps/s", raw_env_rate("minigrid-om-1dlh"), flush=True)
