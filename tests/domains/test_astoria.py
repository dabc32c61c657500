"""Astoria taxi routing: data, env, BN, placements, baselines and metrics."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

nx = pytest.importorskip("networkx")

from precondrl import Enforcer, MemoryTracer, Observer, Verifier  # noqa: E402
from precondrl.domains.astoria import (  # noqa: E402
    GraphError,
    GreedyPolicy,
    MissingEdgeLengthError,
    NonPositiveLengthError,
    NotStronglyConnectedError,
    ShortestPathPolicy,
    StreetNetwork,
    TaxiRoutingEnv,
    Trip,
    TripError,
    UnknownNodeError,
    dijkstra_match,
    dijkstra_route,
    dijkstra_trip_route,
    greedy_reference,
    greedy_route,
    greedy_trip_route,
    load_graph,
    load_network,
    load_node_zones,
    load_trips,
    make_bn,
    make_env,
    make_eval_trips,
    path_ratio,
    path_ratios,
    route_lengths,
    run_episode,
    sample_uniform_trips,
    spl,
    split_nodes,
    split_trips,
    success_rate,
    summarize,
    target_node,
    train_trip_sampler,
)
from precondrl.domains.astoria.env import DELIVERED, IN_TAXI, PAX, TAXI  # noqa: E402


@pytest.fixture(scope="module")
def net() -> StreetNetwork:
    return load_network("astoria")


@pytest.fixture(scope="module")
def zone7() -> StreetNetwork:
    return load_network("astoria-zone7")


class Recorder(gym.Wrapper):
    """Sits under a placement and logs the env actions that actually ran."""

    def __init__(self, env):
        super().__init__(env)
        self.ran = []

    def step(self, a):
        self.ran.append(int(a))
        return self.env.step(a)


def _tiny(tmp_path, edges, *, lengths=True, name="g.graphml"):
    g = nx.MultiDiGraph(crs="epsg:4326")
    for i in range(1 + max(max(u, v) for u, v, *_ in edges)):
        g.add_node(i, x=-73.9 + 0.001 * i, y=40.77 + 0.0005 * (i % 3))
    for e in edges:
        u, v = e[0], e[1]
        attrs = {"length": e[2] if len(e) > 2 else 100.0} if lengths else {"name": "street"}
        g.add_edge(u, v, **attrs)
    path = tmp_path / name
    nx.write_graphml(g, path)
    return path


# ------------------------------------------------------------------------------ data
def test_bundled_graphs_load_with_the_documented_counts(net, zone7):
    g = load_graph("astoria")
    assert (g.number_of_nodes(), g.number_of_edges()) == (735, 1904)
    assert nx.is_strongly_connected(g)
    assert all(isinstance(d["length"], float) and d["length"] > 0 for *_, d in g.edges(data=True))
    assert all(isinstance(d["x"], float) and isinstance(d["y"], float) for _, d in g.nodes(data=True))
    assert all(isinstance(n, int) for n in g.nodes)
    assert net.n_nodes == 735 and net.n_edges == 1903 and net.max_degree == 5  # one pair of parallel streets
    assert net.geographic
    z = load_graph("astoria-zone7")
    assert (z.number_of_nodes(), z.number_of_edges()) == (179, 454) and nx.is_strongly_connected(z)
    assert zone7.n_nodes == 179 and zone7.n_edges == 454


def test_parallel_edges_give_one_slot_with_the_shortest_length(net):
    u, v = 42849809, 42866512
    assert len(net.graph[u][v]) == 2
    i, j = net.index(u), net.index(v)
    assert list(net.out_neighbors(i)).count(j) == 1
    assert net.step_length(i, j) == pytest.approx(min(d["length"] for d in net.graph[u][v].values()))
    assert net.shortest_length(u, v) == pytest.approx(net.step_length(i, j))


def test_network_tables_follow_the_graph(zone7):
    for i in range(zone7.n_nodes):
        u = zone7.nodes[i]
        succ = sorted(zone7.index(v) for v in set(zone7.graph.successors(u)) if v != u)
        assert list(zone7.out_neighbors(i)) == succ
        assert zone7.move_mask(i).sum() == len(succ)
    ei, el = zone7.edge_index()
    assert ei.shape == (2, zone7.n_edges) and el.shape == (zone7.n_edges,) and (el > 0).all()


def test_unknown_node_id_is_a_clear_error(net):
    with pytest.raises(UnknownNodeError, match="123") as exc:
        net.index(123)
    assert isinstance(exc.value, KeyError) and isinstance(exc.value, GraphError)
    assert "network.nodes" in str(exc.value)
    assert net.index(str(net.nodes[0])) == 0  # GraphML string ids are accepted too
    env = TaxiRoutingEnv(net)
    with pytest.raises(UnknownNodeError, match="999"):
        env.reset(options={"trip": (net.nodes[0], 999, net.nodes[1])})
    with pytest.raises(UnknownNodeError):
        net.route_length([net.nodes[0], -5])


def test_bad_graphs_raise_typed_errors(tmp_path):
    ring = [(0, 1), (1, 2), (2, 0)]
    assert load_graph(_tiny(tmp_path, ring)).number_of_edges() == 3
    with pytest.raises(NotStronglyConnectedError, match="keep_largest_scc=True"):
        load_graph(_tiny(tmp_path, ring + [(2, 3)], name="tail.graphml"))
    g = load_graph(_tiny(tmp_path, ring + [(2, 3)], name="tail.graphml"), keep_largest_scc=True)
    assert sorted(g.nodes) == [0, 1, 2]
    with pytest.raises(MissingEdgeLengthError, match="add_edge_lengths"):
        load_graph(_tiny(tmp_path, ring, lengths=False, name="nolen.graphml"))
    with pytest.raises(NonPositiveLengthError, match=r"-3\.0"):
        load_graph(_tiny(tmp_path, [(0, 1, 10.0), (1, 0, -3.0)], name="neg.graphml"))
    with pytest.raises(NonPositiveLengthError, match="0.0"):
        load_graph(_tiny(tmp_path, [(0, 1, 10.0), (1, 0, 0.0)], name="zero.graphml"))
    with pytest.raises(GraphError, match="no GraphML file"):
        load_graph(tmp_path / "missing.graphml")
    with pytest.raises(GraphError, match="undirected"):
        StreetNetwork.from_graph(nx.Graph([(0, 1)]))
    for err in (NotStronglyConnectedError, MissingEdgeLengthError, NonPositiveLengthError):
        assert issubclass(err, ValueError)


def test_in_memory_osmnx_style_graph_routes(tmp_path):
    net = load_network(_tiny(tmp_path, [(0, 1, 5.0), (1, 2, 5.0), (2, 0, 5.0), (0, 2, 20.0)]))
    assert net.max_degree == 2 and net.shortest_length(0, 2) == 10.0
    env = TaxiRoutingEnv(net, [Trip(0, 1, 2)])
    assert env.action_space.n == 5


def test_real_trips_map_to_nodes_of_their_zones(net):
    zones = load_node_zones()
    trips = load_trips(net, seed=3)
    assert len(trips) == 707
    assert trips == load_trips(net, seed=3) and trips != load_trips(net, seed=4)
    from precondrl.domains.astoria.data import load_tlc_trips

    for t, rec in zip(trips, load_tlc_trips(), strict=True):
        assert zones[t.passenger] == rec.pu_zone and zones[t.destination] == rec.do_zone
        assert t.source != t.passenger and t.passenger != t.destination


# ------------------------------------------------------------------------------ split
def test_split_never_leaks_evaluation_endpoints_into_training_goals(net):
    split = split_nodes(net, seed=7)
    assert split.train.isdisjoint(split.held_out)
    assert split.train | split.held_out == set(net.nodes)
    assert len(split.held_out) == round(0.2 * 735)
    assert split == split_nodes(net, seed=7) and split != split_nodes(net, seed=8)
    evals = make_eval_trips(net, split, 5000, seed=1)
    assert len(evals) == 5000
    held_goals = {n for t in evals for n in (t.passenger, t.destination)}
    assert held_goals <= split.held_out
    real = load_trips(net, seed=0, endpoints=split.train)
    sampler = train_trip_sampler(net, split, real_trips=real, real_fraction=0.5)
    rng = np.random.default_rng(0)
    train_goals = {n for _ in range(5000) for t in [sampler(rng)] for n in (t.passenger, t.destination)}
    assert train_goals <= split.train and train_goals.isdisjoint(held_goals)
    # an env fed by the training sampler never targets a held-out node
    env = TaxiRoutingEnv(net, sampler, seed=0)
    for _ in range(50):
        _, info = env.reset()
        assert info["trip"].passenger in split.train and info["trip"].destination in split.train
    tr, ev = split_trips(load_trips(net, seed=0) + evals, split)
    assert all(split.is_train_trip(t) for t in tr) and all(split.is_eval_trip(t) for t in ev)
    assert len(ev) >= 5000
    with pytest.raises(TripError, match="held-out endpoint"):
        train_trip_sampler(net, split, real_trips=evals[:3], real_fraction=1.0)
    with pytest.raises(TripError):
        split_nodes(net, held_out_fraction=1.5)


# ------------------------------------------------------------------------------ env
def test_env_passes_the_gymnasium_checker(zone7):
    from gymnasium.utils.env_checker import check_env

    check_env(TaxiRoutingEnv(zone7, seed=0), skip_render_check=True)


def test_moves_follow_real_edges_and_invalid_slots_are_noops(net):
    env = TaxiRoutingEnv(net, horizon=400, seed=0)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    total = 0.0
    for _ in range(400):
        here = int(obs[TAXI])
        a = int(rng.integers(env.n_move_slots))
        obs, r, term, trunc, info = env.step(a)
        assert env.observation_space.contains(obs)
        if a < net.degree[here]:
            assert int(obs[TAXI]) == net.neighbors[here, a]
            assert net.graph.has_edge(net.nodes[here], net.nodes[int(obs[TAXI])])
            total += net.lengths[here, a]
            assert not info["invalid_move"]
        else:
            assert int(obs[TAXI]) == here and info["invalid_move"]
        assert info["move_mask"].tolist() == env.move_mask().tolist()
        assert info["route_length"] == pytest.approx(total)
        if term or trunc:
            break
    assert trunc and not term and info["steps"] == 400
    assert info["route"] == env.route and net.route_length(env.route) == pytest.approx(total)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(0)


def test_pickup_and_dropoff_only_work_when_legal(net):
    env = TaxiRoutingEnv(net, seed=0)
    trip = Trip(*dijkstra_route(net, net.nodes[10], net.nodes[20])[-2:], net.nodes[30])
    obs, info = env.reset(options={"trip": trip})
    assert info["shortest_length"] == pytest.approx(net.trip_shortest_length(trip))
    obs, r, term, *_ = env.step(env.PICKUP)  # not at the passenger: silently ignored
    assert obs[IN_TAXI] == 0 and r == 0 and not term
    obs, r, term, *_ = env.step(env.DROPOFF)  # no passenger aboard: ignored
    assert obs[DELIVERED] == 0 and not term
    slot = int(np.flatnonzero(net.out_neighbors(net.index(trip.source)) == net.index(trip.passenger))[0])
    obs, *_ = env.step(slot)
    assert obs[TAXI] == obs[PAX]
    obs, r, term, _, info = env.step(env.DROPOFF)  # at the passenger but not aboard: ignored
    assert obs[IN_TAXI] == 0 and info["leg"] == 0
    obs, r, term, _, info = env.step(env.PICKUP)
    assert obs[IN_TAXI] == 1 and r == 0 and not term and info["leg"] == 1
    obs, *_ = env.step(env.PICKUP)  # already aboard: nothing changes
    assert obs[IN_TAXI] == 1
    obs, *_ = env.step(env.WAIT)
    for node in dijkstra_route(net, trip.passenger, trip.destination)[1:]:
        here = int(obs[TAXI])
        assert obs[PAX] == obs[TAXI]  # the passenger rides along
        obs, r, term, *_ = env.step(int(np.flatnonzero(net.out_neighbors(here) == net.index(node))[0]))
        assert r == 0 and not term
    obs, r, term, trunc, info = env.step(env.DROPOFF)
    assert r == 1.0 and term and not trunc and info["success"] and obs[DELIVERED] == 1 and obs[IN_TAXI] == 0
    assert info["route"][0] == trip.source and info["route"][-1] == trip.destination


def test_bad_env_arguments(net):
    with pytest.raises(TripError, match="n_move_slots"):
        TaxiRoutingEnv(net, n_move_slots=3)
    with pytest.raises(TripError, match="horizon"):
        TaxiRoutingEnv(net, horizon=0)
    with pytest.raises(TripError, match="empty"):
        TaxiRoutingEnv(net, [])
    env = TaxiRoutingEnv(net, n_move_slots=7)
    assert env.action_space.n == 10 and make_bn(env).n_actions == 10
    env.reset(seed=0)
    from precondrl import InvalidActionError

    with pytest.raises(InvalidActionError):
        env.step(10)


# ------------------------------------------------------------------------------ BN
def test_bn_follows_figure_4c(net):
    bn = make_bn(TaxiRoutingEnv(net))
    assert bn.n_actions == 8 and bn.navigation == (0, 1, 2, 3, 4)
    assert bn.noop_action == 7 and bn.inert == (7,)
    assert bn.state_names == ("dest", "taxi_pos", "pax_pos", "pax_status")
    assert bn.subgoal_names == ("pax_in_taxi", "deliver")
    assert {sa.name: sa.action for sa in bn.structural} == {"pickup": 5, "dropoff": 6}
    spec = bn.spec()
    assert spec["structural"]["pickup"]["rule"] == "taxi_at_pax & ~pax_in_taxi"
    assert spec["structural"]["dropoff"]["rule"] == "taxi_at_dest & pax_in_taxi & ~deliver"
    assert spec["structural"]["pickup"]["serves"] == "pax_in_taxi" and spec["structural"]["dropoff"]["serves"] == "deliver"
    assert ("taxi_pos", "taxi_at_dest") in bn.edges() and ("taxi_at_pax", "pickup") in bn.edges()


def test_bn_rules_agree_with_the_env_dynamics(net):
    """pickup/dropoff change the state exactly when the BN says they are legal."""
    bn = make_bn(net)
    env = Observer(TaxiRoutingEnv(net, seed=1), bn)
    rng = np.random.default_rng(1)
    seen = {"pickup": set(), "dropoff": set()}
    for ep in range(30):
        trip = sample_uniform_trips(net, 1, seed=ep)[0]
        near = dijkstra_route(net, trip.passenger, trip.destination)
        trip = Trip(trip.source, trip.passenger, near[min(2, len(near) - 1)])  # a short second leg
        obs, _ = env.reset(options={"trip": (near[0], *trip[1:])}) if ep % 2 else env.reset(options={"trip": trip})
        pol = ShortestPathPolicy(net)
        for _ in range(120):
            ev = env.evaluation
            u = env.unwrapped
            assert ev.values()["taxi_at_pax"] == (u._taxi == (u._taxi if u._in_taxi else u._pax))
            assert ev.values()["taxi_at_dest"] == (u._taxi == u._dest)
            assert int(target_node(obs)) == u.target_index
            a = int(rng.choice([pol(obs), u.PICKUP, u.DROPOFF]))
            before = obs.copy()
            legal = bool(ev.action_mask[a])
            obs, r, term, trunc, _ = env.step(a)
            if a in (u.PICKUP, u.DROPOFF):
                changed = not np.array_equal(before[IN_TAXI:], obs[IN_TAXI:])
                assert changed == legal
                seen["pickup" if a == u.PICKUP else "dropoff"].add(legal)
            if term or trunc:
                break
    assert seen == {"pickup": {True, False}, "dropoff": {True, False}}


def test_bn_batch_evaluation_matches_single(net):
    bn = make_bn(net)
    obs = np.array(
        [[3, 3, 9, 0, 0], [3, 5, 9, 0, 0], [9, 9, 9, 1, 0], [4, 4, 9, 1, 0], [9, 9, 9, 0, 1]], dtype=np.float32
    )
    be = bn.evaluate_batch(obs)
    for k, o in enumerate(obs):
        ev = bn.evaluate(o)
        assert be.legal[k].tolist() == ev.legal.tolist() and be.action_mask[k].tolist() == ev.action_mask.tolist()
    assert be.legal.tolist() == [[True, False], [False, False], [False, True], [False, False], [False, False]]
    assert target_node(obs).tolist() == [3, 5, 9, 9, 9]


# ------------------------------------------------------------------------------ placements
def test_enforcer_autofires_pickup_and_dropoff_on_arrival(net):
    bn = make_bn(net)
    tracer = MemoryTracer()
    rec = Recorder(TaxiRoutingEnv(net, seed=0))
    env = Enforcer(rec, bn, tracer=tracer)
    assert env.action_space == gym.spaces.Discrete(5)
    trips = sample_uniform_trips(net, 5, seed=11)
    for trip in trips:
        tracer.events.clear()
        rec.ran.clear()
        res = run_episode(env, ShortestPathPolicy(net), trip=trip)
        assert res.success and res.length == pytest.approx(res.shortest)
        fired = [e for e in tracer.events if e.kind == "autofired"]
        assert [e.structural for e in fired] == [("pickup",), ("dropoff",)]
        route_steps = rec.ran
        k = route_steps.index(5)  # pickup fired exactly when the taxi first stood at the passenger
        assert sum(a < 5 for a in route_steps[:k]) == len(dijkstra_route(net, trip.source, trip.passenger)) - 1
        assert route_steps[-1] == 6 and route_steps.count(5) == 1 and route_steps.count(6) == 1
        assert all(e.legal for e in tracer.events if e.kind in ("fired", "autofired"))


def test_verifier_blocks_illegal_structural_actions(net):
    bn = make_bn(net)
    tracer = MemoryTracer()
    rec = Recorder(TaxiRoutingEnv(net, seed=0))
    env = Verifier(rec, bn, tracer=tracer)
    trip = sample_uniform_trips(net, 1, seed=5)[0]
    env.reset(options={"trip": trip})
    env.step(5)  # pickup away from the passenger
    env.step(6)  # dropoff without a passenger
    assert rec.ran == [7, 7] and [e.kind for e in tracer.events] == ["blocked", "blocked"]
    # a BN-unaware navigator under SV: pickup/dropoff are supplied by the verifier
    res = run_episode(env, GreedyPolicy(net), trip=trip)
    assert res.success
    assert all(e.kind in ("autofired", "fired") and e.legal for e in tracer.events[2:])
    # the same navigator on the raw env never delivers
    raw = run_episode(TaxiRoutingEnv(net, horizon=150), GreedyPolicy(net), trip=trip)
    assert not raw.success and raw.steps == 150


def test_observer_lets_illegal_actions_run_as_noops(net):
    tracer = MemoryTracer()
    rec = Recorder(TaxiRoutingEnv(net, seed=0))
    env = Observer(rec, make_bn(net), tracer=tracer)
    env.reset(options={"trip": sample_uniform_trips(net, 1, seed=5)[0]})
    obs, *_ = env.step(5)
    assert rec.ran == [5] and tracer.events[-1].kind == "illegal" and obs[IN_TAXI] == 0


@pytest.mark.parametrize("placement", ["raw", "baseline", "sv", "se", "sl", "maskable_ppo"])
def test_make_env_placements(placement):
    env = make_env(placement, graph="astoria-zone7", seed=0)
    obs, info = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    if placement == "se":
        assert env.action_space.n == 4 and set(obs) == {"obs", "precond"}
    with pytest.raises(ValueError, match="unknown placement"):
        make_env("nope", graph="astoria-zone7")  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ metrics
def test_metrics_on_hand_made_routes(tmp_path):
    #   0 -> 1 -> 2 is 10 m; 0 -> 2 directly 30 m; 2 -> 0 closes the ring
    net = load_network(_tiny(tmp_path, [(0, 1, 4.0), (1, 2, 6.0), (0, 2, 30.0), (2, 0, 5.0)]))
    routes = [[0, 1, 2], [0, 2], [0, 1, 1, 2], [0, 1]]
    lengths = route_lengths(net, routes)
    assert lengths.tolist() == [10.0, 30.0, 10.0, 4.0]
    success = [True, True, True, False]
    shortest = [net.shortest_length(0, 2)] * 4
    assert shortest[0] == 10.0
    assert success_rate(success) == 0.75
    assert path_ratios(success, lengths, shortest).tolist() == [1.0, 3.0, 1.0]
    assert path_ratio(success, lengths, shortest) == pytest.approx(5 / 3)
    assert path_ratio(success, lengths, shortest, reduce="median") == 1.0
    assert dijkstra_match(success, lengths, shortest) == pytest.approx(2 / 3)
    assert spl(success, lengths, shortest) == pytest.approx((1 + 1 / 3 + 1 + 0) / 4)
    m = summarize(success, lengths, shortest)
    assert (m.n, m.success, m.spl) == (4, 0.75, pytest.approx(7 / 12))
    assert np.isnan(path_ratio([False], [3.0], [1.0])) and spl([False], [3.0], [1.0]) == 0.0
    from precondrl.domains.astoria.metrics import MetricsError

    with pytest.raises(MetricsError, match="episode 1"):
        spl([True, True], [1.0, 1.0], [1.0, 0.0])
    with pytest.raises(MetricsError, match="equal length"):
        spl([True], [1.0, 2.0], [1.0])
    with pytest.raises(MetricsError, match="no episodes"):
        success_rate([])
    with pytest.raises(GraphError, match="no street"):
        net.route_length([2, 1])


# ------------------------------------------------------------------------------ baselines
def test_dijkstra_is_optimal_by_every_metric(net):
    trips = sample_uniform_trips(net, 200, seed=2)
    routes = [dijkstra_trip_route(net, t) for t in trips]
    lengths = route_lengths(net, routes)
    shortest = [net.trip_shortest_length(t) for t in trips]
    m = summarize([True] * len(trips), lengths, shortest)
    assert (m.success, m.dijkstra_match, m.spl) == (1.0, 1.0, pytest.approx(1.0))
    assert m.path_ratio == pytest.approx(1.0)
    for t, r in zip(trips, routes, strict=True):
        assert (r[0], r[-1]) == (t.source, t.destination) and t.passenger in r


def test_greedy_walker_sanity(net):
    s, t = net.nodes[0], net.nodes[1]
    w = greedy_route(net, s, t)
    assert w.reached and w.route[0] == s and w.route[-1] == t
    assert w.length == pytest.approx(net.route_length(w.route)) and w.length >= net.shortest_length(s, t) - 1e-9
    trip = sample_uniform_trips(net, 1, seed=9)[0]
    tw = greedy_trip_route(net, trip)
    env_res = run_episode(make_env("se", graph=net, seed=0), GreedyPolicy(net), trip=trip)
    assert env_res.success and env_res.length == pytest.approx(tw.length)  # env rollout == offline walk
    capped = greedy_route(net, s, net.nodes[-1], max_steps=1)
    assert len(capped.route) <= 2


@pytest.mark.expensive
def test_greedy_reference_on_uniform_pairs(net):
    """Issue reference on 2000 uniform pairs: success 100 %, path ratio 1.22 (median 1.07), SPL 0.88, exact 19 %."""
    m = greedy_reference(net, 2000, seed=0)
    assert m.n == 2000 and m.success == 1.0
    assert 1.10 < m.path_ratio < 1.35 and 1.02 < m.path_ratio_median < 1.12
    assert 0.83 < m.spl < 0.93 and 0.12 < m.dijkstra_match < 0.26
