"""The taxi's GoalVIN reference rows on the zone-7 graph: ``vin_lengths`` drives Dijkstra's routes."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("networkx")
pytest.importorskip("torch_geometric")

from precondrl.core.errors import PrecondError  # noqa: E402
from precondrl.domains.astoria import (  # noqa: E402
    dijkstra_trip_route,
    make_env,
    make_eval_trips,
    run_episode,
    split_nodes,
)
from precondrl.domains.astoria.baselines import vin_reference_policy  # noqa: E402
from precondrl.experiments.references import evaluate_vin_references, taxi_trip_spec, write_results  # noqa: E402
from precondrl.experiments.tables import collect_rows  # noqa: E402

N_TRIPS = 60


@pytest.fixture(scope="module")
def zone7(zone7_net):
    return zone7_net


@pytest.fixture(scope="module")
def trips(zone7):
    return make_eval_trips(zone7, split_nodes(zone7, held_out_fraction=0.2, seed=0), N_TRIPS, seed=1_000_000)


def test_vin_lengths_values_are_minus_the_shortest_distances(zone7):
    pol = vin_reference_policy(zone7, "lengths", iterations=zone7.n_nodes)
    for goal in (0, 17, zone7.n_nodes - 1):
        with torch.no_grad():
            v = pol.model.node_values(pol.graph, [goal])[0].numpy()
        np.testing.assert_allclose(-v * pol.graph.cost_unit, zone7.distances_to(goal), rtol=1e-5, atol=1e-3)


def test_vin_lengths_picks_dijkstras_routes_on_the_held_out_trips(zone7, trips):
    pol = vin_reference_policy(zone7, "lengths")  # the committed variant's 80 backups cover zone 7's routes
    env = make_env("se", graph=zone7, trips=list(trips), features=False)
    for trip in trips:
        r = run_episode(env, pol, trip=trip)
        best = zone7.route_length(dijkstra_trip_route(zone7, trip))
        assert r.success and r.length == pytest.approx(best, rel=1e-6), trip
        assert r.shortest == pytest.approx(best, rel=1e-9)


def test_vin_untrained_is_its_seeded_initialisation_and_leaves_the_callers_rng_alone(zone7):
    torch.manual_seed(123)
    state = torch.random.get_rng_state()
    a, b = vin_reference_policy(zone7, "untrained", seed=1), vin_reference_policy(zone7, "untrained", seed=1)
    assert torch.equal(torch.random.get_rng_state(), state)
    with torch.no_grad():
        ca, cb = a.model.move_costs(a.graph), b.model.move_costs(b.graph)
        c2 = vin_reference_policy(zone7, "untrained", seed=2).model.move_costs(a.graph)
    assert torch.equal(ca, cb) and not torch.equal(ca, c2)
    assert not torch.allclose(ca[a.graph.mask], a.graph.cost[a.graph.mask])  # not the edge lengths
    with pytest.raises(ValueError, match="'learned'"):
        vin_reference_policy(zone7, "learned")  # type: ignore[arg-type]


def test_the_references_are_evaluated_on_the_runs_trips_and_read_by_the_table(tmp_path):
    spec = {**taxi_trip_spec(), "graph": "astoria-zone7", "episodes": 20}
    res = evaluate_vin_references(spec, seeds=(0, 1))
    assert [r["seed"] for r in res["vin_untrained"]] == [0, 1] and len(res["vin_lengths"]) == 1
    lengths = res["vin_lengths"][0]
    assert lengths["success_rate"] == 1.0 and lengths["dijkstra_match"] == 1.0 and lengths["n_trips"] == 20
    for name, rows in res.items():
        write_results(tmp_path, "astoria-taxi", name, rows, command="test")
    table = {r["method"]: r for r in collect_rows("astoria-taxi", tmp_path, reps=50)}
    assert set(table) == {"vin_untrained", "vin_lengths"}
    assert all(r["setting"] == "reference" and r["policy"] == "vin" and r["placement"] is None for r in table.values())
    assert table["vin_untrained"]["n_seeds"] == 2 and table["vin_lengths"]["spl"] == pytest.approx(1.0)
    # trips that are not the run's are caught by the greedy row recomputed on them
    wrong = {**spec, "greedy": {"success_rate": 1.0, "path_ratio": 9.0, "spl": 1.0}, "from_run": "runs/x"}
    with pytest.raises(PrecondError, match="path_ratio"):
        evaluate_vin_references(wrong, seeds=(0,))
