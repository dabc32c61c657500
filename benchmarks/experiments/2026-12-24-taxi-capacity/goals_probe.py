"""Train the paper rows' SE cell (seed 0, its 1M-step schedule) for a few env steps with other TD batch sizes.

The cell's own config (``benchmarks/results/astoria-taxi/se-s0/config.json``) with ``train_every`` and
``goals_per_batch`` replaced, stopped after STEPS env steps of the 1M schedule (epsilon as in the cell at that
point), written as a trainer run directory for ``failure_map.py`` (``RUN_DIR/agent``).
Usage: python goals_probe.py TRAIN_EVERY GOALS_PER_BATCH RUN_DIR STEPS
"""

import json
import sys
import time
from pathlib import Path

from precondrl.domains.astoria.gnn_config import GNNHERConfig
from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer

CELL = Path(__file__).parents[2] / "results" / "astoria-taxi" / "se-s0" / "config.json"

if __name__ == "__main__":
    every, goals, run, steps = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4])
    cfg = json.loads(CELL.read_text())["agent_config"]
    cfg.update(train_every=every, goals_per_batch=goals)
    t0 = time.time()
    tr = GNNHERTrainer(GNNHERConfig(**cfg), run_dir=run / "agent").train(steps)
    print(json.dumps({"train_every": every, "goals_per_batch": goals, "env_steps": tr.env_steps, "updates": tr.updates,
                      "wall_s": round(time.time() - t0, 1)}))
