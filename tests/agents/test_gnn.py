"""GNN + HER navigation agent on the small zone-7 street graph (fast)."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("networkx")

from precondrl.agents.gnn import (  # noqa: E402
    CHECKPOINT,
    GNNConfigError,
    GNNHERConfig,
    GNNHERTrainer,
    GoalGNN,
    GoalVIN,
    GraphTensors,
    HERReplay,
    QTablePolicy,
    vin_values,
)
from precondrl.domains.astoria import load_network, make_env, make_eval_trips, run_episode  # noqa: E402
from precondrl.domains.astoria.experiment import evaluate_policy, evaluate_trainer  # noqa: E402


@pytest.fixture(scope="module")
def net():
    torch.set_num_threads(1)
    return load_network("astoria-zone7")


@pytest.fixture(scope="module")
def graph(net):
    return GraphTensors(net)


def _tiny(**kw):
    base = dict(
        graph="astoria-zone7", steps=3000, hidden=16, iterations=6, n_envs=4, learning_starts=300, train_every=64,
        goals_per_batch=4, uniform_per_goal=64, buffer_size=20_000, checkpoint_every=1000, log_every=1000,
    )
    base.update(kw)
    return GNNHERConfig(**base)


# ------------------------------------------------------------------ network
def test_q_table_shapes_masks_and_terminal(net, graph):
    torch.manual_seed(0)
    m = GoalGNN(16, 4)
    with torch.no_grad():
        q = m.q_values(graph, [0, 5])
    assert q.shape == (2, net.n_nodes, net.max_degree)
    assert torch.isinf(q[:, ~graph.mask]).all() and torch.isfinite(q[:, graph.mask]).all()
    # a move into the goal is worth exactly -edge cost (V(g | g) = 0, terminal)
    g = 5
    preds = [(i, k) for i in range(net.n_nodes) for k in range(net.degree[i]) if net.neighbors[i, k] == g]
    for i, k in preds:
        assert q[1, i, k].item() == pytest.approx(-net.lengths[i, k] / graph.cost_unit, rel=1e-5)
    # values never exceed minus the straight-line distance (admissible by construction)
    with torch.no_grad():
        v = m.node_values(graph, [g])
    assert (v <= -graph.line_units(torch.tensor([g])) + 1e-5).all()


def test_truncated_backprop_keeps_the_values_and_trains_every_part(graph):
    torch.manual_seed(0)
    m = GoalGNN(8, 10, grad_iterations=3)
    v = m.node_values(graph, [2, 7])
    with torch.no_grad():
        assert torch.allclose(v, m.node_values(graph, [2, 7]), atol=1e-6)  # same function with or without grad
    v.sum().backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name  # the encoder trains too (recalled h0)
    with pytest.raises(GNNConfigError, match="grad_iterations"):
        GoalGNN(8, 3, grad_iterations=4)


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


def test_features_are_geometric_only(graph):
    # node inputs: 5 static + 4 goal-relative; nothing depends on shortest paths
    assert graph.static.shape[1] == GraphTensors.n_static
    assert torch.allclose(graph.line_units(torch.tensor([3]))[0, 3], torch.tensor(0.0))


def test_bad_inputs_raise(graph):
    m = GoalGNN(8, 2)
    with pytest.raises(GNNConfigError):
        m.q_values(graph, [graph.n_nodes])
    with pytest.raises(GNNConfigError):
        m.q_values(graph, [])
    with pytest.raises(GNNConfigError):
        GoalGNN(0, 3)
    with pytest.raises(GNNConfigError):
        GraphTensors(object())
    with pytest.raises(GNNConfigError):
        GNNHERConfig(placement="bogus").validate()
    with pytest.raises(GNNConfigError):
        GNNHERConfig(steps=0).validate()
    with pytest.raises(GNNConfigError):
        HERReplay(0, 10)
    with pytest.raises(GNNConfigError):
        QTablePolicy(m, graph, epsilon=1.5)
    r = HERReplay(10, 4)
    with pytest.raises(GNNConfigError):
        r.sample(np.random.default_rng(0), 2)
    with pytest.raises(GNNConfigError):
        r.add_episode([0, 1], [0], [1, 2], [3, 3])


# ------------------------------------------------------------------ HER
def test_her_future_relabelling_is_correct():
    n = 10
    pool = np.ones(n, dtype=bool)
    pool[[7]] = False  # a "held-out" node: never a relabelled goal
    r = HERReplay(100, n, goal_pool=pool)
    # episode A: 0 -> 1 -> 2 -> 7 -> 3 (goal 9 never reached); episode B: 4 -> 5 -> 6 (goal 6)
    r.add_episode([0, 1, 2, 7], [0, 0, 0, 0], [1, 2, 7, 3], [9, 9, 9, 9])
    r.add_episode([4, 5], [1, 1], [5, 6], [6, 6])
    rng = np.random.default_rng(0)
    achieved_a = {0: [1, 2, 3], 1: [2, 3], 2: [3], 7: [3]}  # node -> future achieved goals in the pool
    for _ in range(50):
        b = r.sample(rng, 4, her_ratio=1.0, uniform_per_goal=0)
        assert b.n_relabelled == 4
        for g, nodes, nxt in zip(b.goals, b.node, b.nxt, strict=True):
            assert pool[g]
            start = int(nodes[0])
            if start in achieved_a:
                assert g in achieved_a[start]
            else:
                assert start in (4, 5) and g in (5, 6)
            # the HER segment is contiguous and ends exactly where the goal is achieved
            assert nxt[-1] == g
            assert (nodes[1:] == nxt[:-1]).all()
    b = r.sample(rng, 8, her_ratio=0.0, uniform_per_goal=3)
    assert b.n_relabelled == 0 and set(b.goals) <= {9, 6}
    assert all(len(x) >= 3 for x in b.node)


def test_replay_ring_overwrites_oldest():
    r = HERReplay(5, 10)
    r.add_episode([0, 1, 2], [0, 0, 0], [1, 2, 3], [3, 3, 3])
    r.add_episode([4, 5, 6], [0, 0, 0], [5, 6, 7], [7, 7, 7])
    assert len(r) == 5 and r.total == 6
    b = r.sample(np.random.default_rng(1), 20, her_ratio=1.0, uniform_per_goal=0)
    for nodes in b.node:
        assert 0 not in nodes  # the oldest transition is gone


def test_replay_reach_flags_segments_that_end_on_their_goal_and_sweep_returns_every_move():
    r = HERReplay(100, 10, 3)
    r.add_episode([0, 1, 2], [0, 2, 1], [1, 2, 3], [9, 9, 9])  # goal 9 never reached
    r.add_episode([4, 5], [1, 1], [5, 6], [6, 6])  # reached
    rng = np.random.default_rng(0)
    for _ in range(30):
        b = r.sample(rng, 4, her_ratio=1.0, uniform_per_goal=0, sweep=True)
        for g, nodes, nxt, reach in zip(b.goals, b.node, b.nxt, b.reach, strict=True):
            assert reach > 0 and nxt[reach - 1] == g  # relabelled: the stretch ends on its goal
            swept = set(zip(nodes[reach:].tolist(), nxt[reach:].tolist(), strict=True))
            assert swept == {(0, 1), (1, 2), (2, 3), (4, 5), (5, 6)}
    b = r.sample(rng, 20, her_ratio=0.0, uniform_per_goal=1)
    for g, reach in zip(b.goals, b.reach, strict=True):
        assert (reach > 0) == (g == 6)  # only the episode that reached its goal is a return bound
    r.add_episode([0], [4], [7], [9])  # a slot past the declared width grows the move table
    assert (0, 4, 7) in set(zip(*(a.tolist() for a in r.moves()), strict=True))


def test_return_bound_lifts_td_targets_to_the_real_return(net):
    tr = GNNHERTrainer(_tiny(steps=400, learning_starts=200, train_every=10_000, return_bound=True))
    tr.train()
    seen = []
    orig = torch.nn.functional.huber_loss

    def spy(pred, target, **kw):
        seen.append(target.detach().clone())
        return orig(pred, target, **kw)

    torch.nn.functional.huber_loss = spy
    try:
        tr.rng = np.random.default_rng(5)
        batch = tr.replay.sample(np.random.default_rng(5), tr.config.goals_per_batch, her_ratio=1.0, uniform_per_goal=0)
        tr.rng = np.random.default_rng(5)
        tr.config.her_ratio, tr.config.uniform_per_goal = 1.0, 0
        tr._td_update()
    finally:
        torch.nn.functional.huber_loss = orig
    assert len(seen) == len(batch.goals) and sum(batch.reach) > 0
    for i, target in enumerate(seen):
        r = batch.reach[i]
        n, k = batch.node[i][:r], batch.slot[i][:r]
        ret = -np.cumsum(tr.graph.cost[n, k].numpy()[::-1])[::-1]  # the real return to the goal
        keep = n != batch.goals[i]
        assert (target.numpy()[: keep.sum()] >= ret[keep] - 1e-5).all()


# ------------------------------------------------------------------ training
def test_embedding_computed_once_per_goal_per_update(net):
    tr = GNNHERTrainer(_tiny(steps=600, learning_starts=200, train_every=10_000))
    tr.train()
    before_m, before_t = tr.model.forward_count, tr.target.forward_count
    tr._td_update()
    assert tr.model.forward_count - before_m == tr.config.goals_per_batch
    assert tr.target.forward_count - before_t == tr.config.goals_per_batch
    # acting: one forward per distinct goal, then table lookups
    pol = QTablePolicy(tr.model, tr.graph)
    c0 = tr.model.forward_count
    for _ in range(30):
        pol.move(3, 11)
    pol.move(5, 11)
    assert tr.model.forward_count - c0 == 1


def _random_walk_success(net, trips, seed=0):
    rng = np.random.default_rng(seed)

    def walk(o):
        return int(rng.integers(net.degree[int(o[0])]))

    return evaluate_policy(net, walk, trips, placement="se")["success_rate"]


@pytest.mark.parametrize("cost_loss", [0.0, 1.0])
def test_tiny_vin_training_learns_the_move_costs(net, cost_loss):
    """The VIN plans by construction (even untrained it routes by hop count), so what training must
    show is its cost model approaching the real move lengths, and routes getting shorter."""
    tr = GNNHERTrainer(_tiny(steps=4000, arch="vin", iterations=40, train_every=8, goals_per_batch=8, sweep=True,
                             cost_loss=cost_loss))
    trips = make_eval_trips(net, tr.split, 60, seed=1)
    mask = tr.graph.mask

    def cost_error():
        with torch.no_grad():
            return float((tr.model.move_costs(tr.graph) - tr.graph.cost)[mask].abs().mean())

    err0, spl0 = cost_error(), evaluate_trainer(tr, trips)["spl"]
    tr.train()
    err1, row = cost_error(), evaluate_trainer(tr, trips)
    assert err1 < (0.8 if cost_loss == 0 else 0.5) * err0, (err0, err1)
    assert row["spl"] > spl0 and row["success_rate"] >= 0.95


def test_tiny_training_beats_random_walk(net):
    tr = GNNHERTrainer(_tiny(steps=6000, iterations=8, seed=0))
    tr.train()
    trips = make_eval_trips(net, tr.split, 60, seed=1)
    row = evaluate_trainer(tr, trips)
    rw = _random_walk_success(net, trips)
    assert row["success_rate"] > rw + 0.2
    assert row["n_trips"] == 60 and row["env_steps"] >= 6000


def test_sv_training_is_bn_unaware_and_sl_learns_the_rule(net):
    sv = GNNHERTrainer(_tiny(placement="sv", steps=1500))
    envs = sv._make_envs()
    assert type(envs[0]).__name__ == "TaxiRoutingEnv"  # no BN wrapper while training SV
    sv.train()
    assert len(sv.replay) > 0
    sl = GNNHERTrainer(_tiny(placement="sl", steps=3000))
    sl.train()
    # P_psi must have learnt: pickup at the passenger, nothing while driving
    env = make_env("sl", graph=net)
    obs, _ = env.reset(seed=3)
    u = env.unwrapped
    q_row = np.zeros(net.max_degree)
    assert sl.sl_action(obs, q_row) < net.max_degree  # not at the passenger: a move
    trip = u._trip
    obs, _ = env.reset(options={"trip": (trip.passenger, trip.passenger, trip.destination)})
    assert sl.sl_action(obs, q_row) == u.PICKUP


def test_checkpoint_resume_continues_exactly(tmp_path, net):
    run = tmp_path / "run"
    tr = GNNHERTrainer(_tiny(steps=1500), run_dir=run)
    tr.train()
    assert (run / CHECKPOINT).exists() and (run / "config.json").exists()
    assert json.loads((run / "config.json").read_text())["steps"] == 1500
    again = GNNHERTrainer(_tiny(steps=1500), run_dir=run)
    assert again.env_steps == tr.env_steps and again.updates == tr.updates and again.replay.total == tr.replay.total
    for a, b in zip(tr.model.parameters(), again.model.parameters(), strict=True):
        assert torch.equal(a, b)
    assert again.rng.random() == tr.rng.random()  # RNG state restored
    again.train(2500)
    assert again.env_steps >= 2500 and again.updates > tr.updates
    with pytest.raises(GNNConfigError):
        GNNHERTrainer(_tiny(steps=1500, hidden=8), run_dir=run)


def test_trained_policy_drives_an_se_episode(net):
    tr = GNNHERTrainer(_tiny(steps=500, learning_starts=10_000))
    env = make_env("se", graph=net)
    res = run_episode(env, tr.policy, seed=0)
    assert res.steps >= 1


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


@pytest.mark.parametrize("placement", ["se", "sl"])
def test_an_interrupted_run_resumed_from_its_checkpoint_is_the_uninterrupted_run(tmp_path, net, placement):
    cfg = dict(steps=2500, checkpoint_every=700, log_every=500, table_refresh=300, placement=placement)
    full = GNNHERTrainer(_tiny(**cfg), network=net, run_dir=tmp_path / "full").train()

    class Killed(Exception):
        pass

    def kill_past_1700(tr):  # the last checkpoint was at 1400; rows at 1500 and 2000 come after it
        if tr.env_steps >= 1700:
            raise Killed

    with pytest.raises(Killed):
        GNNHERTrainer(_tiny(**cfg), network=net, run_dir=tmp_path / "cut").train(callback=kill_past_1700)
    resumed = GNNHERTrainer(_tiny(**cfg), network=net, run_dir=tmp_path / "cut")
    assert resumed.env_steps == 1400
    resumed.train()
    for a, b in zip(full.model.parameters(), resumed.model.parameters(), strict=True):
        assert torch.equal(a, b)
    assert resumed.replay.total == full.replay.total and resumed.episodes == full.episodes

    def metrics(run):
        return [json.dumps({k: v for k, v in json.loads(line).items() if k != "wall_s"})
                for line in (run / "metrics.jsonl").read_text().splitlines()]

    assert metrics(tmp_path / "full") == metrics(tmp_path / "cut")  # rows 1500, 2000 redone, not doubled
