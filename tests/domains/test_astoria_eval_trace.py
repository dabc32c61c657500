"""The taxi's evaluation traces every pickup and dropoff, and the audit re-checks each from its values."""

from __future__ import annotations

import json

import pytest

from precondrl.core.audit import audit_trace
from precondrl.core.trace import JsonlTracer
from precondrl.domains.astoria import make_eval_trips, split_nodes
from precondrl.domains.astoria.baselines import GreedyPolicy
from precondrl.domains.astoria.experiment import evaluate_policy


@pytest.mark.parametrize("placement", ["se", "sv"])
def test_the_taxi_evaluation_traces_every_firing_and_its_counts_pass_the_audit(zone7_net, tmp_path, placement):
    trips = make_eval_trips(zone7_net, split_nodes(zone7_net, held_out_fraction=0.2, seed=0), 30, seed=1_000_000)
    path = tmp_path / f"trace_{placement}.jsonl"
    tracer = JsonlTracer(path)
    row = evaluate_policy(zone7_net, GreedyPolicy(zone7_net), trips, placement=placement, tracer=tracer)
    tracer.close()
    (tmp_path / f"eval_{placement}.json").write_text(json.dumps(row))
    counts = row["trace_counts"]
    # the walker proposes moves only: the gate fires each pickup and each dropoff (two per delivered trip)
    assert row["success_rate"] == 1.0 and counts["autofired"] == 2 * len(trips)
    assert counts["illegal"] == 0 and counts["fired"] == 0
    events = [json.loads(line) for line in path.read_text().splitlines()]
    assert len(events) == 2 * len(trips) and {e["placement"] for e in events} == {placement}
    assert all(e["rules"] and e["values"] for e in events)  # the rule and the predicate values that allowed it
    audit = audit_trace(path)
    assert audit.ok and audit.counts_match and audit.illegal_firings == 0 and audit.events == len(events)
