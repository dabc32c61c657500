import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PRECONDRL_RAW_RATE_STEPS", "300")  # training runs measure the raw env briefly (subprocesses too)

try:  # hypothesis searches at random locally; under CI the same fixed search every run, so a red CI is a regression
    from hypothesis import settings

    settings.register_profile("ci", derandomize=True, database=None)
    if os.environ.get("CI"):
        settings.load_profile("ci")
except ImportError:  # the dev extra is not installed: the property tests are skipped or fail on their own import
    pass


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
