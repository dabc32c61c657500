import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PRECONDRL_RAW_RATE_STEPS", "300")  # training runs measure the raw env briefly (subprocesses too)


@pytest.fixture(scope="session")
def zone7_net():
    """The small zone-7 street graph (179 nodes) of the taxi tests, loaded once."""
    pytest.importorskip("networkx")
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from precondrl.domains.astoria import load_network

    return load_network("astoria-zone7")


@pytest.fixture(scope="session")
def zone7_graph(zone7_net):
    """``zone7_net`` compiled to the GNN's tensors."""
    from precondrl.agents.graph_tensors import GraphTensors

    return GraphTensors(zone7_net)
