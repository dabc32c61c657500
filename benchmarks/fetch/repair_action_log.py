"""Add the env-reset positions to an action log written before logs recorded them, then resume as usual.

Usage: python benchmarks/fetch/repair_action_log.py RUN_DIR STATS POSITIONS [POSITIONS ...]
  e.g. python benchmarks/fetch/repair_action_log.py runs/deep-utd2-ln-ebp-rank/fetch-pick-place/baseline-s0 \
         replay_stats.txt 19999
  (that STATS file: git show 0700ba4:benchmarks/results/deep-utd2-ln-ebp-rank/partial/baseline-s0-100k/replay_stats.txt)

A resume from `replay_buffer.pkl` cuts the buffer's last episode and resets the env (seeded with the run's
seed), so the stored transitions no longer form one stream. Logs written since commit 5c9f251 (2026-12-17) record where
(`resets`); older logs do not, and their replay fails the digest check from the first such resume on.
Each POSITIONS argument is one guess, comma-separated buffer positions (a resume from the checkpoint at
step c of a run never resumed before stores its next transition at position c - 1). The guesses are
replayed in order. A guess is accepted if it reproduces the digest, or, since a log from another CPU can
differ in the last bits everywhere, if `replay_stats.py RUN_DIR 10000` on the rebuilt buffer prints exactly
STATS, the same statistics of the recorded buffer (cube moved, lifted, closer, solved: per 10k steps, to
0.1 %; a wrong guess or a drifting replay changes them at once). The accepted guess and a fingerprint of
the rebuilt buffer go into RUN_DIR's action log (the format `--resume` now checks), and the rebuilt buffer
is saved as RUN_DIR/replay_buffer.pkl, so that `--resume` needs no second replay. Nothing is written if no
guess is accepted.

STATS must come from the same `replay_stats.py` as the rebuilt buffer's. The two repairs of 2026-12-17 (5c9f251) compared
the 50-step-block statistics of the version at commit 7d24900; since 2026-12-17 (after 7d24900) `replay_stats.py` cuts
episodes where the buffer's own `ep_start` says, so check those repairs out at 7d24900 to repeat them.
"""

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from precondrl.agents.sac_her import ACTION_LOG, _write_action_log
from precondrl.core.errors import CheckpointError
from precondrl.experiments.runs import _build_sac

run, stats = Path(sys.argv[1]), Path(sys.argv[2]).read_text()
guesses = [[int(p) for p in arg.split(",") if p] for arg in sys.argv[3:]]
replay_stats = Path(__file__).with_name("replay_stats.py")
if (run / "replay_buffer.pkl").exists():
    sys.exit(f"{run}/replay_buffer.pkl exists: resume from it, there is nothing to repair")
config = json.loads((run / "config.json").read_text())
with np.load(run / ACTION_LOG) as data:
    actions, digest = data["actions"], data["digest"]
tried = []
for resets in guesses:
    trial = run / "replay_actions.trial.npz"
    np.savez_compressed(trial, actions=actions, digest=digest, resets=np.asarray(resets, dtype=np.int64))
    agent = _build_sac(config)
    agent.run = run
    agent.load(run / "checkpoint.zip")
    t = time.perf_counter()
    try:
        agent._replay_action_log(trial)
        exact = True
    except CheckpointError:
        exact = False
    finally:
        trial.unlink()
    buf = agent.model.replay_buffer
    agent.model.save_replay_buffer(run / "replay_buffer.pkl")
    same_stats = subprocess.run([sys.executable, str(replay_stats), str(run), "10000"], capture_output=True,
                                text=True, check=True).stdout == stats
    tried.append({"resets": resets, "digest_equal": exact, "stats_equal": same_stats,
                  "replay_s": round(time.perf_counter() - t, 1)})
    if exact or same_stats:
        _write_action_log(run / ACTION_LOG, buf, len(actions), resets)
        break
    (run / "replay_buffer.pkl").unlink()
print(json.dumps({"run": str(run), "transitions": len(actions), "tried": tried}))
sys.exit(0 if (run / "replay_buffer.pkl").exists() else 1)
