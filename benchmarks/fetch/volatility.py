"""How much one update burst moves a trained Fetch policy's success, live actor vs Polyak average.

Usage: python benchmarks/fetch/volatility.py RUN_DIR BURSTS [DECAY] [EPISODES] [TRACE] > RESULT.jsonl

Loads the run's final checkpoint and replay buffer, then runs BURSTS more update bursts of the run's
own size (``gradient_steps`` gradient steps each, as in training) and after each evaluates the live
actor and a Polyak average of it (decay DECAY per gradient step, default 0.995, started at the
loaded weights) on the same EPISODES (default 100) seeded episodes. Nothing is written to RUN_DIR.
For baseline, se and se_targets runs (an SL run's evaluation env also needs its trained head).
With TRACE (a number of episodes), each burst whose live actor scores under 50 % also prints, for
that many failed episodes, the gripper-minus-cube offset and the live action every 5 steps.
"""

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.logger import configure

from precondrl.agents.sac_her import evaluate_success
from precondrl.experiments.runs import get_domain, load_agent


def main() -> None:
    run, bursts = Path(sys.argv[1]), int(sys.argv[2])
    decay = float(sys.argv[3]) if len(sys.argv) > 3 else 0.995
    episodes = int(sys.argv[4]) if len(sys.argv) > 4 else 100
    trace = int(sys.argv[5]) if len(sys.argv) > 5 else 0
    config = json.loads((run / "config.json").read_text())
    agent, _ = load_agent(run, config["placement"])
    model = agent.model
    model.set_logger(configure(None, []))
    model.load_replay_buffer(run / "replay_buffer.pkl")
    model.policy_ema, model.ema_params = decay, model._actor_weights()
    dom = get_domain(config["env_id"])
    kw = dom.env_kwargs(config.get("env_config"))

    def make() -> object:
        return dom.make_env(config["placement"], **kw)

    seed = 2_000_000 + int(model.num_timesteps)
    steps = int(config["agent_config"]["gradient_steps"])
    batch = int(config["agent_config"]["batch_size"])
    for b in range(bursts + 1):
        if b:
            model.train(gradient_steps=steps, batch_size=batch)
        live = evaluate_success(model, make, episodes, seed, averaged=False)["success_rate"]
        avg = evaluate_success(model, make, episodes, seed)["success_rate"]
        print(json.dumps({"burst": b, "gradient_steps": b * steps, "live": live, "averaged": avg}), flush=True)
        if trace and live < 0.5:
            _trace_failures(model, make(), seed, trace)


def _trace_failures(model: Any, env: Any, seed: int, n: int) -> None:
    k = 0
    while n > 0:
        obs, _ = env.reset(seed=seed + k)
        rows = []
        for t in range(50):
            action, _ = model.predict(obs, deterministic=True)
            o = obs["observation"]
            if t % 5 == 4 or t == 49:
                rows.append({"t": t, "gripper_minus_cube": np.round(o[0:3] - o[3:6], 3).tolist(),
                             "action": np.round(action, 2).tolist()})
            obs, _, _, _, info = env.step(action)
        if not info["is_success"]:
            print(json.dumps({"failed_episode_seed": seed + k, "steps": rows}), flush=True)
            n -= 1
        k += 1


if __name__ == "__main__":
    main()
