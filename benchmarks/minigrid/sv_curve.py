"""SV against the baseline along the baseline's own learning curve (ObstructedMaze-1Dlh).

Usage: python benchmarks/minigrid/sv_curve.py CONFIG_JSON OUT_DIR STEP [STEP ...] [--episodes N]

Trains a fresh baseline with the run config ``CONFIG_JSON`` (the committed 10M-step baseline's, so
the learning-rate schedule is the real run's), saves a snapshot run directory at each STEP (env
steps; the first update at or past it), stops after the last, then evaluates every snapshot as the
baseline, as SV (auto-fire and block) and as SV without auto-firing, on the same fresh seeds.
Writes ``OUT_DIR/step-<N>/`` (config + eval files) and prints one JSON object per snapshot.

Why: our 10M baselines end at 100 % success, so SV (which only changes the policy's structural
actions) cannot beat them; the paper's SV > baseline was measured against an 88.8 % baseline. The
snapshots show where along the curve SV helps and where its auto-firing starts to hurt.
"""

import argparse
import json
from pathlib import Path
from typing import Any

from precondrl.experiments.runs import _build_agent, evaluate_run


class _Done(Exception):
    pass


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("config")
    p.add_argument("out")
    p.add_argument("steps", type=int, nargs="+")
    p.add_argument("--episodes", type=int, default=500)
    a = p.parse_args()
    config = json.loads(Path(a.config).read_text())
    out = Path(a.out)
    agent = _build_agent(config)
    todo = sorted(a.steps)
    snaps: list[Path] = []

    def snapshot(row: dict[str, Any]) -> None:
        if todo and row["global_step"] >= todo[0]:
            todo.pop(0)
            d = out / f"step-{row['global_step']}"
            agent.save(d / "checkpoint.pt")
            (d / "config.json").write_text(json.dumps(config, indent=2))
            snaps.append(d)
            if not todo:
                raise _Done

    try:
        agent.learn(out / "train", callback=snapshot)
    except _Done:
        pass
    for d in snaps:
        row: dict[str, Any] = {"snapshot": d.name}
        for placement in ("baseline", "sv", "sv_block"):
            res = evaluate_run(d, episodes=a.episodes, placement=placement)
            row["env_steps"] = res["env_steps"]
            row[placement] = {"success": res["success_rate"], "norm_return": round(res["norm_return"], 4),
                              "illegal": res["trace_counts"].get("illegal", 0)}
            (d / f"trace_{placement}.jsonl").unlink(missing_ok=True)  # the counts are in eval_*.json
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
