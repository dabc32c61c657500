"""``make demo``: a couple of minutes of SE training on ObstructedMaze-1Dlh, against two references."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from precondrl.experiments.registry import get_domain
from precondrl.experiments.runs import EVAL_SEED, EpisodePolicy, evaluate_run, run_episodes, train

ENV = "minigrid-om-1dlh"


def demo(steps: int = 150_000, episodes: int = 100, out: str = "runs/demo",
         agent_overrides: dict[str, object] | None = None) -> dict[str, float]:
    """Train SE for ``steps`` steps, evaluate it on ``episodes`` fresh seeds beside two random references, print all.

    Args:
        steps: SE training steps (PPO+RND navigates, the BN fires the structural actions).
        episodes: evaluation episodes per row, on the same fresh seeds.
        out: where the run (``se-s0``, replaced if present) and the BN picture are written.
        agent_overrides: agent config fields to override (``--set``).

    Returns:
        Success rates: ``se`` (the trained policy), ``random_se`` (random navigation under SE) and
        ``random_raw`` (a random policy on the unwrapped env).
    """
    dom = get_domain(ENV)
    root = Path(out)
    run = root / "se-s0"
    if run.exists():
        shutil.rmtree(run)
    png = dom.make_bn().render(str(root / "bn.png"))
    print(f"[1/3] training SE (PPO+RND navigates, the BN fires structural actions) for {steps} steps ...")
    train(ENV, "se", steps, 0, run, progress=True, agent_overrides=agent_overrides)
    print(f"[2/3] evaluating on {episodes} fresh seeds ...")
    se = evaluate_run(run, episodes)

    def random_policy(n: int) -> EpisodePolicy:  # uniform over n actions, from each episode's own draws
        return lambda obs, masks, u: (u[:, 0] * n).astype(int)

    raw = run_episodes(lambda: dom.make_env("baseline"), random_policy(7), episodes, EVAL_SEED, t_max=dom.t_max)
    rse = run_episodes(lambda: dom.make_env("se"), random_policy(3), episodes, EVAL_SEED, t_max=dom.t_max)
    print("[3/3] results (success over the same fresh seeds)")
    print(f"  random policy, unwrapped env (7 actions) : {100 * raw['success_rate']:5.1f} %")
    print(f"  random navigation under SE              : {100 * rse['success_rate']:5.1f} %")
    print(f"  trained SE policy ({steps} steps)       : {100 * se['success_rate']:5.1f} %  "
          f"(normalised return {se['norm_return']:.3f})")
    print(f"  trace summary (SE, {episodes} episodes)  : {json.dumps(se['trace_counts'])}")
    print(f"  illegal structural firings under SE     : {se['trace_counts'].get('illegal', 0)}")
    print(f"  random policy's illegal firings (raw)   : {raw['trace_counts'].get('illegal', 0)}")
    print(f"  every firing is in {run / 'trace_se.jsonl'}; the BN picture is {png}")
    return {"se": se["success_rate"], "random_se": rse["success_rate"], "random_raw": raw["success_rate"]}
