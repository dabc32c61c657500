"""Where does closing the open gripper catch the cube? A sweep on the real FetchPickAndPlace-v4.

Usage: python benchmarks/fetch/grasp_zone.py [STEP_CM] > grasp_zone.json

For each offset ``d`` of the gripper from the cube's centre on a grid (x, y in -4..4 cm, z in -2..2 cm),
an episode moves the open gripper above ``cube + d`` (5 cm up), lowers it to ``cube + d``, stands
still and closes the fingers for 8 steps, then lifts 5 cm. The closing *caught* the cube when the
BN's ``holding`` holds after the closing and the cube rose with the gripper (more than 2 cm). The
result is the set of offsets where the grasp rule's effect follows: what the rule's zone must
contain to be complete for a policy that closes from a standstill, and must not exceed to be sound.
"""

from __future__ import annotations

import itertools
import json
import sys

import numpy as np

from precondrl.domains import fetch


def trial(env, d: np.ndarray, seed: int, gain: float = 10.0) -> dict:
    obs, _ = env.reset(seed=seed)
    bn = fetch.make_bn()

    def go(target_fn, grip: float, steps: int, tol: float = 0.003) -> None:
        nonlocal obs
        for _ in range(steps):
            g = obs["observation"][0:3]
            t = target_fn()
            if np.linalg.norm(t - g) < tol:
                break
            a = np.append(np.clip((t - g) * gain, -1, 1), grip).astype(np.float32)
            obs, *_ = env.step(a)

    cube0 = obs["observation"][3:6].copy()
    go(lambda: cube0 + d + np.array([0, 0, 0.05]), 1.0, 25)
    go(lambda: cube0 + d, 1.0, 15)
    reached = obs["observation"][0:3] - obs["observation"][3:6]
    for _ in range(8):
        obs, *_ = env.step(np.array([0, 0, 0, -1], dtype=np.float32))
    held = bool(bn.evaluate(obs).values()["holding"])
    z0 = obs["observation"][5]
    lift_to = obs["observation"][0:3] + np.array([0, 0, 0.05])
    go(lambda: lift_to, -1.0, 10)
    rose = float(obs["observation"][5] - z0)
    return {"d": d.round(3).tolist(), "reached": reached.round(4).tolist(), "holding": held,
            "rose": round(rose, 4), "caught": bool(held and rose > 0.02)}


def main() -> None:
    step = float(sys.argv[1]) / 100 if len(sys.argv) > 1 else 0.01
    xs = np.round(np.arange(-0.04, 0.04 + 1e-9, step), 3)
    zs = np.round(np.arange(-0.02, 0.02 + 1e-9, step), 3)
    env = fetch.make_env("raw")
    rows = []
    for k, (dx, dy, dz) in enumerate(itertools.product(xs, xs, zs)):
        rows.append(trial(env, np.array([dx, dy, dz]), seed=k))
    caught = [r for r in rows if r["caught"]]
    print(json.dumps({"step_m": step, "trials": len(rows), "caught": len(caught), "rows": rows}, indent=0))
    for axis, name in enumerate("xyz"):
        vals = sorted({r["d"][axis] for r in caught})
        print(f"{name}: caught at offsets {vals}", file=sys.stderr)


if __name__ == "__main__":
    main()
