"""The message-passing GNN and the taxi's GNN + HER trainer on the small zone-7 street graph (fast)."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("networkx")

from precondrl.agents.goal_gnn import GoalGNN  # noqa: E402
from precondrl.agents.goal_replay import HERReplay  # noqa: E402
from precondrl.agents.graph_tensors import GNNConfigError, GraphTensors  # noqa: E402
from precondrl.domains.astoria import load_network, make_env, make_eval_trips, run_episode  # noqa: E402
from precondrl.domains.astoria.experiment import evaluate_policy, evaluate_trainer  # noqa: E402
from precondrl.domains.astoria.gnn_config import GNNHERConfig  # noqa: E402
from precondrl.domains.astoria.gnn_policy import QTablePolicy  # noqa: E402
from precondrl.domains.astoria.gnn_trainer import CHECKPOINT, GNNHERTrainer  # noqa: E402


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


@pytest.mark.expensive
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


@pytest.mark.parametrize(("train_every", "rounds"), [(2, 100), (4, 50), (6, 33), (8, 25)])
def test_train_every_below_n_envs_runs_every_due_round(net, train_every, rounds):
    # 4 envs step in lockstep (4 env steps a round): a round every 2 env steps is two per lockstep step
    tr = GNNHERTrainer(_tiny(steps=200, n_envs=4, learning_starts=10**6, train_every=train_every))
    calls = []
    tr._train_round = lambda losses: calls.append(tr.env_steps)  # type: ignore[method-assign]
    tr.train()
    assert tr.env_steps == 200 and len(calls) == rounds


def _random_walk_success(net, trips, seed=0):
    rng = np.random.default_rng(seed)

    def walk(o):
        return int(rng.integers(net.degree[int(o[0])]))

    return evaluate_policy(net, walk, trips, placement="se")["success_rate"]


@pytest.mark.expensive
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


@pytest.mark.expensive
def test_tiny_training_beats_random_walk(net):
    tr = GNNHERTrainer(_tiny(steps=6000, iterations=8, seed=0))
    tr.train()
    trips = make_eval_trips(net, tr.split, 60, seed=1)
    row = evaluate_trainer(tr, trips)
    rw = _random_walk_success(net, trips)
    assert row["success_rate"] > rw + 0.2
    assert row["n_trips"] == 60 and row["env_steps"] >= 6000


@pytest.mark.expensive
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


@pytest.mark.expensive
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


@pytest.mark.expensive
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
        return [json.dumps({k: v for k, v in json.loads(line).items() if k != "time/wall_s"})
                for line in (run / "metrics.jsonl").read_text().splitlines()]

    assert metrics(tmp_path / "full") == metrics(tmp_path / "cut")  # rows 1500, 2000 redone, not doubled
