"""GoalMetricGNN: a learned message-passing net with a quasimetric readout, no planner inside (fast)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("networkx")

from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors  # noqa: E402
from precondrl.agents.metric_gnn import INPUTS, GoalMetricGNN, GoalRefinedMetricGNN  # noqa: E402
from precondrl.domains.astoria import make_eval_trips  # noqa: E402
from precondrl.domains.astoria.experiment import evaluate_policy  # noqa: E402
from precondrl.domains.astoria.gnn_config import GNNHERConfig  # noqa: E402
from precondrl.domains.astoria.gnn_policy import QTablePolicy  # noqa: E402
from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer  # noqa: E402


def _trained_like(model: GoalMetricGNN) -> GoalMetricGNN:
    """Give the (zero-initialised) embedding head random weights, as training would."""
    with torch.no_grad():
        for p in model.out[-1].parameters():
            p.normal_(0.0, 0.3)
    return model


def _base_of(model: GoalMetricGNN, extra: str) -> GoalMetricGNN:
    """A plain GoalMetricGNN of ``model``'s sizes holding its weights, less those whose names start with ``extra``."""
    base = GoalMetricGNN(hidden=model.hidden, iterations=model.iterations, embed=model.embed)
    base.load_state_dict({k: v for k, v in model.state_dict().items() if not k.startswith(extra)})
    return base


class _Recording:
    """A GraphTensors stand-in that records which attributes the model reads."""

    def __init__(self, graph: GraphTensors) -> None:
        self._graph, self.read = graph, set()

    def __getattr__(self, name: str) -> Any:
        self.read.add(name)
        return getattr(self._graph, name)


def test_reads_only_its_listed_inputs(zone7_graph):
    torch.manual_seed(0)
    model = GoalMetricGNN(hidden=8, iterations=2, embed=4)
    rec = _Recording(zone7_graph)
    model.node_values(rec, [0, 3])  # type: ignore[arg-type]
    # geometry, degrees and the move table; no route, hop count or distance to a goal
    assert rec.read <= {"static", "cost", "heading", "nbr", "mask", "move_src", "move_slot", "n_nodes", "n_slots",
                        "span_km", "km_per_unit", "check_goals"}, rec.read
    assert "line_units" not in rec.read and "pos_km" not in rec.read
    assert zone7_graph.static.shape[1] == len(INPUTS["node"])
    assert model._edge_features(zone7_graph).shape[-1] == len(INPUTS["edge"])


def test_laplacian_positional_encodings_are_the_graphs_smoothest_eigenvectors_and_an_input(zone7_graph):
    pe = zone7_graph.laplacian_pe(4)
    n = zone7_graph.n_nodes
    assert pe.shape == (n, 4) and pe is zone7_graph.laplacian_pe(4)  # computed once per k
    assert torch.allclose(pe.T @ pe / n, torch.eye(4), atol=1e-4)  # orthonormal, scaled by sqrt(N)
    assert torch.all(pe[pe.abs().argmax(0), torch.arange(4)] > 0)  # each sign fixed
    assert torch.allclose(zone7_graph.laplacian_pe(2), pe[:, :2])  # the smoothest first
    for bad in (0, n):
        with pytest.raises(GNNConfigError, match="laplacian_pe"):
            zone7_graph.laplacian_pe(bad)
    torch.manual_seed(0)
    model = _trained_like(GoalMetricGNN(hidden=8, iterations=2, embed=4, lap_pe=3))
    rec = _Recording(zone7_graph)
    model.node_values(rec, [0, 3])  # type: ignore[arg-type]
    assert "laplacian_pe" in rec.read and "line_units" not in rec.read and "pos_km" not in rec.read
    assert model.enc[0].in_features == len(INPUTS["node"]) + 3
    model.node_values(zone7_graph, [0, 9]).sum().backward()
    assert torch.any(model.enc[0].weight.grad[:, len(INPUTS["node"]):] != 0)  # the encodings reach the values
    with pytest.raises(GNNConfigError, match="lap_pe"):
        GoalMetricGNN(lap_pe=-1)


def test_the_move_head_starts_at_the_quasimetrics_q_and_learns(zone7_graph):
    torch.manual_seed(3)
    headed = _trained_like(GoalMetricGNN(hidden=8, iterations=2, embed=4, move_head=6))
    plain = _base_of(headed, "head.")
    rec = _Recording(zone7_graph)
    q = headed.q_values(rec, [0, 3])  # type: ignore[arg-type]
    assert "line_units" not in rec.read and "pos_km" not in rec.read
    assert torch.equal(q, plain.q_values(zone7_graph, [0, 3]))  # the correction starts at zero
    with torch.no_grad():
        headed.head[-1].weight.normal_(0.0, 0.3)
        headed.head[0].bias.normal_(0.0, 0.3)
    q = headed.q_values(zone7_graph, [0, 9])
    assert torch.all(torch.isinf(q[:, ~zone7_graph.mask]))  # invalid slots stay -inf
    with torch.no_grad():  # the split first layer is the head on the concatenated per-move features
        g, graph = torch.tensor([0, 9]), zone7_graph
        a, s_ = headed.embeddings(graph)
        phi = torch.cat([a, s_], dim=1)
        rel = phi[None] - phi[g][:, None]
        v = headed.node_values(graph, g)
        q0 = -graph.cost[None] + v[:, graph.nbr]
        res = ((q0 - v[..., None]) / (graph.span_km / graph.km_per_unit)).clamp(-1.0, 1.0)[..., None]
        b, n, d = q0.shape
        feat = torch.cat([rel[:, :, None].expand(b, n, d, -1), rel[:, graph.nbr],
                          headed._edge_features(graph)[None].expand(b, -1, -1, -1), res], dim=-1)
        explicit = (q0 + headed.head(feat).squeeze(-1)).masked_fill(~graph.mask[None], float("-inf"))
        assert torch.allclose(q.detach(), explicit, atol=1e-4)
    q.masked_fill(~zone7_graph.mask[None], 0.0).sum().backward()
    for name, p in headed.named_parameters():
        assert p.grad is not None and torch.any(p.grad != 0), name
    with pytest.raises(GNNConfigError, match="move_head"):
        GoalMetricGNN(move_head=-1)
    with pytest.raises(GNNConfigError, match="move_head"):
        GNNHERConfig(arch="metric", refine=4, move_head=8).validate()


def test_the_refinement_reads_the_same_inputs_starts_at_the_base_values_and_learns(zone7_graph):
    torch.manual_seed(5)
    refined = GoalRefinedMetricGNN(hidden=8, iterations=2, embed=4, refine=3)
    base = _base_of(refined, "z_")
    rec = _Recording(zone7_graph)
    v = refined.node_values(rec, [0, 3])  # type: ignore[arg-type]
    assert "line_units" not in rec.read and "pos_km" not in rec.read
    assert torch.allclose(v, base.node_values(zone7_graph, [0, 3]))  # the correction starts at zero
    assert torch.all(v[[0, 1], [0, 3]] == 0)
    _trained_like(refined)
    with torch.no_grad():
        refined.z_out.weight.normal_(0.0, 0.3)
    refined.q_values(zone7_graph, [0, 9]).masked_fill(~zone7_graph.mask[None], 0.0).sum().backward()
    for name, p in refined.named_parameters():
        assert p.grad is not None and torch.any(p.grad != 0), name
    with pytest.raises(GNNConfigError, match="refine"):
        GoalRefinedMetricGNN(refine=0)


def test_node_states_are_computed_once_without_gradients_and_follow_every_weight_update(zone7_graph):
    torch.manual_seed(3)
    model = _trained_like(GoalRefinedMetricGNN(hidden=8, iterations=2, embed=4, refine=2))
    target = GoalRefinedMetricGNN(hidden=8, iterations=2, embed=4, refine=2)
    target.load_state_dict(model.state_dict())
    target.requires_grad_(False)  # a target net: cached even with gradients enabled
    with torch.no_grad():
        acting = model.node_values(zone7_graph, [0, 4])
        assert model._node_states(zone7_graph) is model._node_states(zone7_graph)  # one message passing
    online = model.node_values(zone7_graph, [0, 4])  # with gradients: computed afresh, the same values
    assert online.requires_grad and torch.equal(acting, online.detach())
    assert target._node_states(zone7_graph) is target._node_states(zone7_graph)
    assert torch.equal(target.node_values(zone7_graph, [0, 4]), acting)
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    online.sum().backward()
    opt.step()  # an optimiser step: the acting cache is stale
    with torch.no_grad():
        after = model.node_values(zone7_graph, [0, 4])
    assert not torch.equal(after, acting) and torch.equal(after, model.node_values(zone7_graph, [0, 4]).detach())
    assert torch.equal(target.node_values(zone7_graph, [0, 4]), acting)  # not synced yet
    target.load_state_dict(model.state_dict())  # the sync
    assert torch.equal(target.node_values(zone7_graph, [0, 4]), after)


def test_embeddings_do_not_depend_on_the_goal_and_values_are_a_quasimetric(zone7_graph):
    torch.manual_seed(1)
    model = _trained_like(GoalMetricGNN(hidden=16, iterations=3, embed=8))
    goals = torch.arange(zone7_graph.n_nodes)
    with torch.no_grad():
        v = model.node_values(zone7_graph, goals)  # (G, N): V(n | g) = -d(n, g)
        d = -v.T  # d[n, g]
    assert torch.all(d >= 0) and torch.all(torch.diagonal(d) == 0)
    # the triangle inequality d(x, z) <= d(x, y) + d(y, z) for every y (up to float rounding)
    x, z = 5, 17
    assert torch.all(d[x, z] <= d[x, :] + d[:, z] + 1e-3)
    assert not torch.allclose(d, d.T)  # asymmetric: one-way streets are representable
    # one goal's values do not change when other goals share the batch
    with torch.no_grad():
        alone = model.node_values(zone7_graph, [7])
    assert torch.allclose(alone[0], v[7], atol=1e-5)


def test_every_parameter_gets_a_gradient(zone7_graph):
    torch.manual_seed(2)
    model = _trained_like(GoalMetricGNN(hidden=8, iterations=2, embed=4))
    model.q_values(zone7_graph, [0, 9]).masked_fill(~zone7_graph.mask[None], 0.0).sum().backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.any(p.grad != 0), name


def test_untrained_it_does_not_route(zone7_net, zone7_graph):
    """Unlike GoalVIN (whose untrained backups already route by hop count), nothing in it plans: untrained,
    its values are minus the straight-line distance, and greedy moves on them get stuck on most trips."""
    torch.manual_seed(3)
    trainer = GNNHERTrainer(GNNHERConfig(graph="astoria-zone7", arch="metric", hidden=16, iterations=4, embed=8,
                                         n_envs=2, steps=100))
    trips = make_eval_trips(zone7_net, trainer.split, 40, seed=1)
    row = evaluate_policy(zone7_net, QTablePolicy(trainer.model, zone7_graph), trips, placement="se")
    assert row["success_rate"] < 0.6, row


def test_bad_sizes_raise():
    with pytest.raises(GNNConfigError, match="embed"):
        GoalMetricGNN(embed=0)
    with pytest.raises(GNNConfigError, match="arch"):
        GNNHERConfig(arch="planner").validate()


def _distances(graph: GraphTensors, goals: list[int]) -> np.ndarray:
    """Shortest-route costs to each goal (Bellman-Ford on the move table): the test's oracle, never the net's input."""
    nbr, cost, mask = graph.nbr.numpy(), graph.cost.numpy(), graph.mask.numpy()
    out = []
    for g in goals:
        d = np.full(graph.n_nodes, np.inf)
        d[g] = 0.0
        for _ in range(graph.n_nodes):
            nd = np.where(mask, cost + d[nbr], np.inf).min(axis=1)
            nd[g] = 0.0
            if np.array_equal(nd, d):
                break
            d = nd
        out.append(d)
    return np.stack(out)


@pytest.mark.expensive
def test_tiny_training_moves_the_values_towards_the_route_costs(zone7_net):
    torch.manual_seed(4)
    cfg = GNNHERConfig(graph="astoria-zone7", arch="metric", hidden=16, iterations=4, embed=8, steps=4000, n_envs=4,
                       learning_starts=300, train_every=32, goals_per_batch=16, sweep=True, buffer_size=20_000,
                       target_every=10, log_every=1000, checkpoint_every=100_000)
    tr = GNNHERTrainer(cfg)
    goals = [int(g) for g in np.flatnonzero(tr.goal_pool)[:20]]
    truth = _distances(tr.graph, goals)

    def error() -> float:
        with torch.no_grad():
            return float(np.abs(-tr.model.node_values(tr.graph, goals).numpy() - truth).mean())

    before = error()
    tr.train()
    after = error()
    assert after < 0.8 * before, (before, after)
