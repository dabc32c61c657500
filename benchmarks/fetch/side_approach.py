"""Can the gripper reach the cube's centre moving sideways at cube height, fingers open?

Usage: python benchmarks/fetch/side_approach.py [SEEDS]

A scripted controller on the raw FetchPickAndPlace-v4 (no BN): for each seed whose cube lies on the
robot's side of the gripper (x < 1.26, where the crashed se_targets policies stall), it moves the
gripper 5 cm past the cube in +x and 8 cm up, down to cube height, then straight at the cube's
centre, gripper open. Prints the gripper-minus-cube offset before and after the sideways move and
how far the cube moved, one JSON line per seed.
"""

import json
import sys

import gymnasium as gym
import numpy as np


def _move(env: gym.Env, obs: dict, target: np.ndarray, steps: int = 15) -> dict:
    for _ in range(steps):
        delta = np.clip((target - obs["observation"][:3]) / 0.05, -1, 1)  # one unit of action = 5 cm
        obs, *_ = env.step(np.r_[delta, 1.0])  # gripper open
    return obs


def main() -> None:
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    env = gym.make("FetchPickAndPlace-v4", max_episode_steps=200)
    for seed in range(int(sys.argv[1]) if len(sys.argv) > 1 else 40):
        obs, _ = env.reset(seed=seed)
        cube = obs["observation"][3:6].copy()
        if cube[0] > 1.26:
            continue
        obs = _move(env, obs, cube + [0.05, 0, 0.08])
        obs = _move(env, obs, cube + [0.05, 0, -0.008])
        beside = obs["observation"][:3] - obs["observation"][3:6]
        obs = _move(env, obs, obs["observation"][3:6] + [0.0, 0, -0.008])
        after = obs["observation"][:3] - obs["observation"][3:6]
        print(json.dumps({"seed": seed, "beside": np.round(beside, 3).tolist(), "after": np.round(after, 3).tolist(),
                          "cube_moved_m": round(float(np.linalg.norm(obs["observation"][3:6] - cube)), 4)}))


if __name__ == "__main__":
    main()
