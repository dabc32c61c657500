"""The taxi's ``*_visited`` variants: a run's own Q tables with a visited set per leg, at evaluation only."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("networkx")

from precondrl.core.audit import audit_trace  # noqa: E402
from precondrl.core.trace import JsonlTracer  # noqa: E402
from precondrl.domains.astoria import make_eval_trips  # noqa: E402
from precondrl.domains.astoria.experiment import evaluate_policy, evaluate_trainer  # noqa: E402
from precondrl.domains.astoria.gnn_config import GNNHERConfig  # noqa: E402
from precondrl.domains.astoria.gnn_policy import QTablePolicy  # noqa: E402
from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer  # noqa: E402
from precondrl.experiments.domain_hooks import taxi_method  # noqa: E402
from precondrl.experiments.tables import method_label, setting_of  # noqa: E402

SMALL = {"graph": "astoria-zone7", "arch": "metric", "hidden": 16, "iterations": 4, "embed": 8, "n_envs": 2, "steps": 100}


def _trainer(placement: str = "se") -> GNNHERTrainer:
    torch.manual_seed(3)
    return GNNHERTrainer(GNNHERConfig(placement=placement, **SMALL))


@pytest.mark.parametrize("placement", ["se", "sv"])
def test_a_visited_set_routes_the_trips_on_which_greedy_values_cycle(zone7_net, zone7_graph, tmp_path, placement):
    """Untrained, the values are minus the straight-line distance: greedy moves on them get stuck on most trips
    (test_metric_gnn), and with the greedy walker's visited set the same values reach every goal."""
    trainer = _trainer()
    trips = make_eval_trips(zone7_net, trainer.split, 40, seed=1)
    plain = evaluate_policy(zone7_net, QTablePolicy(trainer.model, zone7_graph), trips, placement=placement)
    path = tmp_path / f"trace_{placement}_visited.jsonl"
    with JsonlTracer(path) as tracer:
        visited = evaluate_policy(zone7_net, QTablePolicy(trainer.model, zone7_graph, avoid_revisits=True), trips,
                                  placement=placement, tracer=tracer)
    assert plain["success_rate"] < 0.6 and visited["success_rate"] == 1.0, (plain, visited)
    (tmp_path / f"eval_{placement}_visited.json").write_text(json.dumps(visited))
    audit = audit_trace(path)  # a guarded placement's trace: every pickup and dropoff legal
    assert audit.ok and audit.counts_match and audit.illegal_firings == 0 and audit.events == 2 * len(trips)


def test_without_the_visited_set_the_rows_are_the_tables_and_reset_forgets_the_legs(zone7_graph):
    trainer = _trainer()
    pol = QTablePolicy(trainer.model, zone7_graph)
    goal = 5
    table = pol.table(goal).copy()
    for here in (0, 1, 0, 1):
        assert np.array_equal(pol.row(here, goal), table[here])  # nothing remembered: the Q row itself
    nbr, valid = zone7_graph.nbr.numpy(), zone7_graph.mask.numpy()
    # a two-way street u <-> v where v has a third way out, to w
    u, v, w = next((u, v, w) for u in range(len(nbr)) for v in nbr[u][valid[u]] if u in nbr[v][valid[v]]
                   for w in nbr[v][valid[v]] if w not in (u, v) and goal not in (u, v, w))
    vis = QTablePolicy(trainer.model, zone7_graph, avoid_revisits=True)
    vis.row(u, goal)
    row = vis.row(v, goal)  # u is visited on this leg, v too: the moves to fresh nodes are the ones left
    visits = np.array([int(j in (u, v)) for j in nbr[v]])
    assert np.array_equal(row, np.where(valid[v] & (visits == 0), table[v], -np.inf))
    assert not np.isfinite(row[list(nbr[v]).index(u)]) and np.isfinite(row[list(nbr[v]).index(w)])
    vis.reset()
    assert np.array_equal(vis.row(v, goal), table[v])  # a new episode: nothing visited but v, which it is on
    assert np.array_equal(vis.table(goal), table)  # the tables are the net's, untouched by the visits


def test_sl_with_a_visited_set_is_recorded_in_its_row(zone7_net):
    trainer = _trainer("sl")
    trips = make_eval_trips(zone7_net, trainer.split, 10, seed=1)
    row = evaluate_trainer(trainer, trips, avoid_revisits=True)
    assert row["avoid_revisits"] is True and "avoid_revisits" not in evaluate_trainer(trainer, trips)
    assert trainer.policy.avoid_revisits is False  # training acts without it


def test_the_visited_rows_are_variants_of_their_placement():
    assert [taxi_method(p, {"agent_config": {"arch": "metric"}}) for p in ("se_visited", "sv_visited")] == \
        ["se_visited", "sv_visited"]
    assert taxi_method("se_visited", {"agent_config": {"arch": "vin"}}) == "se_vin_visited"
    assert setting_of("se_visited") == "variant" and method_label("astoria-taxi", "sl_visited").startswith("SL + visited")
