"""Check on a real checkpoint that replaying its action log rebuilds its replay buffer exactly.

Usage: python benchmarks/fetch/replay_check.py RUN_DIR > replay_check.json

Copies RUN_DIR's config, model and replay buffer to a scratch directory, writes the action log from the
buffer (export_action_log), builds the run's agent, loads the model and replays the log through a fresh
training env (the digest check of a resume), then compares every array of the rebuilt buffer with the
pickled one. Reports the sizes and the replay's wall time.
"""

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.save_util import load_from_pkl

from precondrl.agents.sac_her import ACTION_LOG, export_action_log
from precondrl.experiments.runs import _build_sac

run = Path(sys.argv[1])
with tempfile.TemporaryDirectory() as tmp:
    scratch = Path(tmp)
    for name in ("config.json", "checkpoint.zip", "replay_buffer.pkl"):
        shutil.copy(run / name, scratch / name)
    log = export_action_log(scratch)
    pickled = load_from_pkl(scratch / "replay_buffer.pkl")
    n = int(pickled.pos)
    agent = _build_sac(json.loads((scratch / "config.json").read_text()))
    agent.run = scratch
    agent.load(scratch / "checkpoint.zip")
    t = time.perf_counter()
    agent._replay_action_log(log)  # raises CheckpointError if the digest differs
    seconds = time.perf_counter() - t
    rebuilt = agent.model.replay_buffer
    equal = {f"{part}.{k}": bool(np.array_equal(getattr(rebuilt, part)[k][:n], getattr(pickled, part)[k][:n]))
             for part in ("observations", "next_observations") for k in getattr(pickled, part)}
    equal |= {name: bool(np.array_equal(getattr(rebuilt, name)[:n], getattr(pickled, name)[:n]))
              for name in ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length")}
    print(json.dumps({"run": str(run), "transitions": n, "replay_s": round(seconds, 1),
                      "replay_steps_per_s": round(n / seconds, 1), "all_equal": all(equal.values()),
                      "equal": equal, "bytes": {"replay_buffer.pkl": (scratch / "replay_buffer.pkl").stat().st_size,
                                                ACTION_LOG: log.stat().st_size,
                                                "checkpoint.zip": (scratch / "checkpoint.zip").stat().st_size}},
                     indent=1))
