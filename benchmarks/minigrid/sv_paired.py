"""SV against its own baseline as a paired comparison, episode by episode (ObstructedMaze-1Dlh).

Usage: python benchmarks/minigrid/sv_paired.py RUN_DIR [EPISODES [DROP_RULE:DROP_AUTOFIRE [FIRST_SEED]]] > paired.json
(the BN's ``make_bn`` options, default ``ball_route:ball_beside``; ``local:legal`` is the BN of
the commits before 1e5bccf; episodes use env seeds FIRST_SEED.., default ``EVAL_SEED``)

Every episode is run six times on the same env seed and the same policy draws
(``run_episodes``' per-episode stream and ``coupled_sample``): as the baseline, as SV without
auto-firing (``sv_block``), as the paper's SV (``sv``: block + auto-fire, where the BN's
``fire_when`` holds), as SV auto-firing only in place of a blocked proposal
(``autofire="on_block"``), as ``sv_block`` whose blocked draws are
redrawn among all legal actions (the semantics before commit f2cb245), and as ``sv_block`` without
the mask, where the verifier replaces a blocked proposal by the no-op (``done``). Under the coupled sampler an SV run is
the baseline's own trajectory until the first step where the BN changes the action: the mask
binds (the policy's draw was an illegal structural action and is redrawn among the legal ones)
or the verifier auto-fires. So every difference in outcome is caused by such a step, and the
script records them: per SV variant, how many episodes the BN touched, the outcome table
(baseline x SV success), and for each episode SV lost, the first steps where the BN acted, with
the predicate and subgoal values that made it act.
"""

import json
import sys
from collections import Counter
from typing import Any

import numpy as np

from precondrl.domains.obstructed_maze import FlatObservation, make_bn
from precondrl.experiments.registry import get_domain
from precondrl.experiments.runs import EVAL_SEED, episode_draws, load_agent
from precondrl.placements.wrappers import Verifier, verifier_masks

ACTION_NAMES = ["left", "right", "forward", "pickup", "drop", "toggle", "done"]
SHOWN = ("front_is_key", "front_is_ball", "front_droppable", "carrying_key", "hands_empty", "door_opened")


def run(agent: Any, env: Any, seed: int, masked: str | None) -> dict[str, Any]:
    """One episode. ``masked``: None (the baseline), ``"verifier"`` (the policy redraws only what SV
    would block, among the non-structural actions: ``verifier_masks``, what ``precondrl eval`` does)
    or ``"legal"`` (redraw among all legal actions, another structural one included: sb3-contrib's
    ``action_masks()`` semantics). Returns the outcome and the steps where the BN acted."""
    obs, _ = env.reset(seed=seed)
    draws = episode_draws(seed)
    events: list[dict[str, Any]] = []
    bn = env.get_wrapper_attr("bn")
    for t in range(10_000):
        u = draws.random((1, 2))
        free = int(agent.act(obs[None], None, u=u)[0])
        proposed = free
        if masked:
            mask = env.get_wrapper_attr("action_masks")()[None]
            kept, fallback = verifier_masks(bn, mask) if masked == "verifier" else (mask, None)
            proposed = int(agent.act(obs[None], kept, u=u, fallback=fallback)[0])
        values = env.get_wrapper_attr("evaluation").values()
        obs, r, term, trunc, info = env.step(proposed)
        ev = info["precond"]["event"]
        kind = "redrawn" if proposed != free else (ev.kind if ev is not None else None)
        if kind in ("redrawn", "autofired", "blocked"):
            events.append({"t": t, "policy_draw": ACTION_NAMES[free], "proposed": ACTION_NAMES[proposed],
                           "executed": ACTION_NAMES[int(ev.executed_action) if ev is not None else proposed],
                           "kind": kind, "refused": [sa.name for sa in bn.structural if sa.action == free],
                           "fired": list(ev.structural) if ev is not None and kind == "autofired" else [],
                           **{k: values[k] for k in SHOWN}})
        if term or trunc:
            return {"success": bool(r > 0), "length": t + 1, "events": events}
    raise RuntimeError("episode did not end")


def main() -> None:
    run_dir, episodes = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 500
    drop_rule, drop_autofire = (sys.argv[3] if len(sys.argv) > 3 else "ball_route:ball_beside").split(":")
    first_seed = int(sys.argv[4]) if len(sys.argv) > 4 else EVAL_SEED
    agent, config = load_agent(run_dir, "sv")
    dom = get_domain(config["env_id"])
    bn = make_bn(drop_rule=drop_rule, drop_autofire=drop_autofire)  # type: ignore[arg-type]
    envs = {p: dom.make_env(p, max_steps=int(config["max_steps"]), bn=bn) for p in ("baseline", "sv_block", "sv")}
    envs["sv_on_block"] = FlatObservation(Verifier(dom.make_env("raw", max_steps=int(config["max_steps"])), bn,
                                                   autofire="on_block"))
    seeds = [first_seed + k for k in range(episodes)]
    base = [run(agent, envs["baseline"], s, masked=None) for s in seeds]
    out: dict[str, Any] = {"run": run_dir, "env_steps": agent.global_step, "episodes": episodes,
                           "eval_seed": first_seed, "bn": {"drop_rule": drop_rule, "drop_autofire": drop_autofire},
                           "baseline_success": float(np.mean([b["success"] for b in base]))}
    for name, placement, masked in (("sv_block", "sv_block", "verifier"), ("sv", "sv", "verifier"),
                                    ("sv, autofire on_block", "sv_on_block", "verifier"),
                                    ("sv_block, legal redraw", "sv_block", "legal"),
                                    ("sv_block, no-op", "sv_block", None)):
        rows = [run(agent, envs[placement], s, masked=masked) for s in seeds]
        touched = [i for i, r in enumerate(rows) if r["events"]]
        untouched_same = all(rows[i]["length"] == base[i]["length"] and rows[i]["success"] == base[i]["success"]
                             for i in range(episodes) if i not in set(touched))
        outcome = Counter(f"baseline {'won' if base[i]['success'] else 'lost'}, sv {'won' if r['success'] else 'lost'}"
                          for i, r in enumerate(rows))
        lost = [i for i in touched if base[i]["success"] and not rows[i]["success"]]
        first = Counter((e["policy_draw"], e["kind"]) for i in touched for e in rows[i]["events"][:1])
        out[name] = {
            "success": float(np.mean([r["success"] for r in rows])),
            "episodes_touched": len(touched),
            "untouched_episodes_identical_to_baseline": untouched_same,
            "outcomes": dict(outcome),
            "first_bn_action_in_touched_episodes": {f"{a} -> {k}": n for (a, k), n in first.most_common()},
            "lost_episodes": [{"seed": seeds[i], "baseline_length": base[i]["length"], "sv_length": rows[i]["length"],
                               "n_bn_actions": len(rows[i]["events"]), "first_bn_actions": rows[i]["events"][:4]}
                              for i in lost],
        }
        print(name, out[name]["success"], len(touched), dict(outcome), file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
