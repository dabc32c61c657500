"""The value-iteration graph network: its values are best routes, and its fixed-point gradient is exact."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("networkx")

from precondrl.agents.goal_vin import GoalVIN, vin_values  # noqa: E402
from precondrl.agents.graph_tensors import GNNConfigError  # noqa: E402
from precondrl.domains.astoria.gnn_config import GNNHERConfig  # noqa: E402


@pytest.fixture(scope="module")
def net(zone7_net):
    return zone7_net


@pytest.fixture(scope="module")
def graph(zone7_graph):
    return zone7_graph


def test_vin_values_are_the_best_routes_under_its_learned_costs(net, graph):
    import networkx as nx

    torch.manual_seed(0)
    m = GoalVIN(8, iterations=net.n_nodes)  # enough backups for every route of the graph
    with torch.no_grad():
        c_hat = m.move_costs(graph).numpy()
        v = m.node_values(graph, [4, 9]).numpy()
        q = m.q_values(graph, [4]).numpy()
    dg = nx.DiGraph()
    for i in range(net.n_nodes):
        for k in range(net.degree[i]):
            dg.add_edge(i, int(net.neighbors[i, k]), w=float(c_hat[i, k]))
    for row, goal in enumerate((4, 9)):
        dist = nx.single_source_dijkstra_path_length(dg.reverse(), goal, weight="w")
        assert np.allclose(v[row], [-dist[i] for i in range(net.n_nodes)], atol=1e-4)
    assert (c_hat[graph.mask.numpy()] > 0).all()
    assert np.isinf(q[0][~graph.mask.numpy()]).all() and q.shape == (1, net.n_nodes, net.max_degree)
    with pytest.raises(GNNConfigError, match="arch"):
        GNNHERConfig(arch="transformer").validate()


@pytest.mark.parametrize("backup", ["pyg", "gather"])
def test_vin_early_fixed_point_keeps_values_and_gradients_of_every_iteration(graph, backup):
    torch.manual_seed(1)
    full = GoalVIN(8, iterations=graph.n_nodes, backup=backup, implicit_grad=False)
    ref = GoalVIN(8, iterations=graph.n_nodes, backup="pyg", implicit_grad=False)
    ref.load_state_dict(full.state_dict())
    goals = [3, 11, 20]
    v = full.node_values(graph, goals)
    assert 0 < full.last_iterations < graph.n_nodes  # it stopped at the fixed point
    grads = torch.autograd.grad(v.sum(), list(full.parameters()))
    # the same net without the early stop: one more backup changes nothing, gradients included
    ref_v = ref.node_values(graph, goals)
    ref_v = ref.backup(ref_v.T, graph.value_edge_index,
                       ref.move_costs(graph)[graph.move_src, graph.move_slot][:, None]).T.masked_fill(
        torch.nn.functional.one_hot(torch.tensor(goals), graph.n_nodes).bool(), 0.0)
    ref_grads = torch.autograd.grad(ref_v.sum(), list(ref.parameters()))
    torch.testing.assert_close(v, ref_v)
    for a, b in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    with pytest.raises(GNNConfigError, match="backup"):
        GoalVIN(8, backup="sparse")


def test_vin_fixed_point_gradient_equals_backprop_through_the_backups(graph):
    torch.manual_seed(2)
    implicit = GoalVIN(8, iterations=graph.n_nodes)
    unrolled = GoalVIN(8, iterations=graph.n_nodes, implicit_grad=False)
    unrolled.load_state_dict(implicit.state_dict())
    goals = [0, 5, 17, 30]
    weights = torch.randn(len(goals), graph.n_nodes)  # an arbitrary downstream loss
    grads = []
    for m in (implicit, unrolled):
        q = m.q_values(graph, goals)
        loss = (m.node_values(graph, goals) * weights).sum() + q[q.isfinite()].sum()
        grads.append(torch.autograd.grad(loss, list(m.cost_net.parameters())))
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4)
    with torch.no_grad():
        torch.testing.assert_close(implicit.node_values(graph, goals), unrolled.node_values(graph, goals))


def test_vin_values_of_two_nets_in_one_loop_match_each_net_alone(graph):
    torch.manual_seed(3)
    online, target = GoalVIN(8, iterations=graph.n_nodes), GoalVIN(8, iterations=graph.n_nodes)
    target.requires_grad_(False)
    goals = [2, 7, 40]
    v, v_t = vin_values(graph, goals, [online, target])
    alone = online.node_values(graph, goals)
    torch.testing.assert_close(v, alone)
    with torch.no_grad():
        torch.testing.assert_close(v_t, target.node_values(graph, goals))
    assert v.requires_grad and not v_t.requires_grad
    g_joint = torch.autograd.grad(v.sum(), list(online.cost_net.parameters()))
    g_alone = torch.autograd.grad(alone.sum(), list(online.cost_net.parameters()))
    for a, b in zip(g_joint, g_alone, strict=True):
        torch.testing.assert_close(a, b)
