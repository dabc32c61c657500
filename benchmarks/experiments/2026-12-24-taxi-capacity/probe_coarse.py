"""supervised_probe.py with the coarse_refine.py prototype as the net: python probe_coarse.py STEPS K=V,K=V,... [GOALS_PER_BATCH]"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import coarse_refine  # noqa: E402
import supervised_probe  # noqa: E402

from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer  # noqa: E402

kw = {k: int(v) for k, v in (kv.split("=") for kv in sys.argv[2].split(","))}
GNNHERTrainer._make_model = lambda self: coarse_refine.CoarseRefined(**kw)
goals = int(sys.argv[3]) if len(sys.argv) > 3 else 16
print(json.dumps(supervised_probe.main(int(sys.argv[1]), {"arch": "metric", "goals_per_batch": goals}), indent=1))
