"""Wrong grounding, measured: SV, SE and SL on ObstructedMaze-1Dlh under a NoisyBN.

Usage: python benchmarks/minigrid/noisy_bn.py OUT.json EPISODES P[,P...] RUN_DIR...
(resumable: rows already in OUT.json are kept and skipped)

Each RUN_DIR is a trained run (its placement from config.json: ``baseline`` runs are evaluated as
SV, ``se`` as SE, ``sl`` as SL). For every flip probability p the placement's BN is
``NoisyBN(make_bn(), p)``: each predicate bit is misread with probability p at every step, re-seeded
from each episode's reset seed, so the same p and seed give the same trajectory. Underneath the
placement an ``Observer`` with the *true* BN traces what really ran, so a structural action that
ran while its true rule was false counts as ``illegal`` (a silently ignored action, in MiniGrid).
Episodes use seeds EVAL_SEED.. (never seen in training) and the evaluation's own per-episode
policy draws, so two p values are compared on the same episodes.
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from precondrl.domains import obstructed_maze as om
from precondrl.experiments.runs import EVAL_SEED, load_agent, run_episodes
from precondrl.placements.wrappers import verifier_masks

PLACEMENT_OF = {"baseline": "sv", "se": "se", "sl": "sl"}


class Count:
    """A tracer that counts the true BN's events (shared by the evaluation's envs)."""

    def __init__(self) -> None:
        self.kinds: Counter[str] = Counter()

    def record(self, event: Any) -> None:
        self.kinds[event.kind] += 1


def noisy_env(placement: str, p: float, truth: Count, max_steps: int) -> gym.Env[Any, Any]:
    """``placement`` over NoisyBN(p), with the true BN's Observer underneath (p = 0 included)."""
    return om.make_env(placement, max_steps=max_steps, bn_flip_p=p, truth_tracer=truth)


def evaluate(run: Path, p: float, episodes: int) -> dict[str, Any]:
    agent, config = load_agent(run)
    placement = PLACEMENT_OF[config["placement"]]
    bn = om.make_bn()
    truth = Count()

    def policy(obs: np.ndarray, masks: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        if placement == "sv" and masks is not None:  # as `precondrl eval --placement sv`: the noisy BN's mask
            kept, fallback = verifier_masks(bn, masks)
            return agent.act(obs, kept, deterministic=False, u=u, fallback=fallback)
        return agent.act(obs, masks, deterministic=False, u=u)

    t0 = time.perf_counter()
    res = run_episodes(lambda: noisy_env(placement, p, truth, int(config["max_steps"])), policy, episodes, EVAL_SEED,
                       t_max=om.DEFAULT_MAX_STEPS, use_masks=placement == "sv")
    fired, illegal = truth.kinds["fired"], truth.kinds["illegal"]
    return {"run": str(run), "placement": placement, "seed": config["seed"], "train_steps": config["steps"],
            "trained_flip_p": float((config.get("env_config") or {}).get("bn_flip_p", 0.0)),
            "flip_p": p, "episodes": episodes, "success_rate": res["success_rate"], "norm_return": res["norm_return"],
            "structural_ran": fired + illegal, "illegal_under_true_bn": illegal,
            "illegal_rate": illegal / (fired + illegal) if fired + illegal else 0.0,
            "illegal_per_episode": illegal / episodes, "gate_counts": res["trace_counts"],
            "success": res["success"], "wall_s": round(time.perf_counter() - t0, 1)}


def main(argv: list[str]) -> None:
    out, episodes, ps, runs = Path(argv[0]), int(argv[1]), [float(x) for x in argv[2].split(",")], argv[3:]
    rows = json.loads(out.read_text()) if out.exists() else []
    done = {(r["run"], r["flip_p"]) for r in rows}
    for run in runs:
        for p in ps:
            if (str(Path(run)), p) in done:
                continue
            row = evaluate(Path(run), p, episodes)
            rows.append(row)
            out.write_text(json.dumps(rows, indent=1))
            print(f"{row['placement']} s{row['seed']} p={p}: success {100 * row['success_rate']:.1f} %, "
                  f"illegal {row['illegal_under_true_bn']} of {row['structural_ran']} structural "
                  f"({100 * row['illegal_rate']:.1f} %), {row['wall_s']} s", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
