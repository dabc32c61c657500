import json
import sys

import torch

from precondrl.domains.astoria import make_eval_trips
from precondrl.domains.astoria.experiment import evaluate_trainer
from precondrl.domains.astoria.gnn_config import GNNHERConfig
from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer

torch.set_num_threads(1)
n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
tr = GNNHERTrainer(GNNHERConfig(arch="metric", hidden=32, iterations=6, embed=16, steps=1))
trips = make_eval_trips(tr.network, tr.split, n, seed=1_000_000)
print(json.dumps(evaluate_trainer(tr, trips)))
