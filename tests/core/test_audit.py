"""audit_trace / ``precondrl audit``: real traces pass, tampered ones fail, committed ones prove 0 SV/SE illegal firings."""

import gzip
import json
from pathlib import Path

import numpy as np
import pytest
from toys import KeyDoorLine, key_door_bn

from precondrl import Enforcer, JsonlTracer, Observer, Verifier, audit_path, audit_trace
from precondrl.cli import main
from precondrl.core.audit import AuditError, slot_holds
from precondrl.experiments.runs import run_episodes

REPO = Path(__file__).resolve().parents[2]


def _write_run(run: Path, placement: str, wrap, n_actions: int, episodes: int = 16) -> Path:
    """Evaluate a random policy the way ``precondrl eval`` does: a JSONL trace and eval_<placement>.json."""
    run.mkdir(parents=True, exist_ok=True)
    tracer = JsonlTracer(run / f"trace_{placement}.jsonl")

    def policy(obs, masks, u):
        return (u[:, 0] * n_actions).astype(int)

    res = run_episodes(lambda: wrap(KeyDoorLine(), key_door_bn(), tracer=tracer), policy, episodes, seed=0, n_envs=4)
    tracer.close()
    (run / f"eval_{placement}.json").write_text(json.dumps({"trace_counts": res["trace_counts"]}))
    return run / f"trace_{placement}.jsonl"


@pytest.fixture
def runs(tmp_path):
    return {"se": _write_run(tmp_path / "se-s0", "se", Enforcer, 2),
            "sv": _write_run(tmp_path / "baseline-s0", "sv", Verifier, 5),
            "baseline": _write_run(tmp_path / "baseline-s0", "baseline", Observer, 5)}


def _rewrite(path: Path, edit) -> int:
    """Apply ``edit(event) -> event | None`` to the first event it changes; returns its 1-based line."""
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        new = edit(json.loads(line))
        if new is not None:
            if new == "drop":
                del lines[i]
            else:
                lines[i] = json.dumps(new)
            path.write_text("\n".join(lines) + "\n")
            return i + 1
    raise AssertionError("no event to tamper with")


def test_real_traces_pass_and_their_counts_match(runs, capsys):
    report = audit_path(runs["se"].parents[1])
    assert report.ok and len(report.traces) == 3
    by = {t.placement: t for t in report.traces}
    assert all(t.counts_match is True for t in report.traces)
    assert by["se"].counts["autofired"] > 0 and by["se"].illegal_firings == 0
    assert by["sv"].counts["blocked"] > 0 and by["sv"].illegal_firings == 0
    assert by["baseline"].illegal_firings == by["baseline"].counts["illegal"] > 0  # counted, not a violation
    totals = report.totals()
    assert totals["sv_illegal_firings"] == totals["se_illegal_firings"] == 0 and totals["violations"] == 0
    assert main(["audit", str(runs["se"].parent)]) == 0
    assert "counts match eval" in capsys.readouterr().out


def test_a_tampered_value_is_an_illegal_se_firing(runs, capsys):
    def forget_key(e):
        if e["structural"] == ["toggle_door"]:
            return {**e, "values": {**e["values"], "has_key": False}}
        return None

    line = _rewrite(runs["se"], forget_key)
    a = audit_trace(runs["se"])
    assert not a.ok and a.illegal_firings == 1 and a.counts_match is True
    assert a.violations[0].line == line and "toggle_door" in a.violations[0].message
    assert main(["audit", str(runs["se"])]) == 1
    assert f"line {line}: autofired ['toggle_door'] with rule(s) false" in capsys.readouterr().out


def test_a_dropped_or_relabelled_event_fails(runs):
    _rewrite(runs["sv"], lambda e: "drop" if e["kind"] == "blocked" else None)
    a = audit_trace(runs["sv"])
    assert not a.ok and a.counts_match is False and a.violations[-1].line == 0 and "blocked" in a.violations[-1].message
    line = _rewrite(runs["baseline"], lambda e: {**e, "kind": "illegal", "legal": False} if e["kind"] == "fired" else None)
    b = audit_trace(runs["baseline"])
    assert not b.ok and any(v.line == line and "its rule held" in v.message for v in b.violations)
    _rewrite(runs["se"], lambda e: {**e, "placement": "sl"})
    assert any("placement 'sl' in a se trace" in v.message for v in audit_trace(runs["se"]).violations)


def test_malformed_lines_and_missing_paths(tmp_path, capsys):
    p = tmp_path / "trace_se.jsonl"
    p.write_text('{"kind": "autofired"}\nnot json\n')
    a = audit_trace(p)
    assert a.n_violations == 2 and "malformed event" in a.violations[0].message and a.counts_match is None
    with pytest.raises(AuditError, match="no trace at"):
        audit_trace(tmp_path / "nope.jsonl")
    assert main(["audit", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def _slot_event(kind, placement, values, legal=True):
    return {"step": 3, "episode": 0, "placement": placement, "kind": kind, "policy_action": [0.1, 0.2, 0.3],
            "executed_action": [0.0, 0.0, 0.0, -1.0], "structural": ["grasp"], "legal": legal,
            "rules": {"grasp": "fingers_open & ~holding & reached"}, "values": values, "active_subgoal": "grasped",
            "blocked": [] if kind != "blocked" else ["grasp"], "reset_seed": 0}


def test_compound_firings_are_legal_by_the_rule_or_the_slots_hold(tmp_path):
    at = {"fingers_open": True, "holding": False, "reached": True}
    held = {"fingers_open": False, "holding": True, "reached": True}  # rule false, hold true: a legal start
    nothing = {"fingers_open": False, "holding": False, "reached": True}
    run = tmp_path / "fetch-pick-place" / "se_targets-s0"
    run.mkdir(parents=True)
    trace = run / "trace_se_targets.jsonl.gz"
    with gzip.open(trace, "wt") as fh:
        for v in (at, held):
            fh.write(json.dumps(_slot_event("autofired", "se", v)) + "\n")
    with pytest.raises(AuditError, match="hold"):
        audit_trace(trace)
    assert audit_trace(trace, holds={"grasp": "holding"}).ok
    (run / "config.json").write_text(json.dumps({"env_id": "fetch-pick-place"}))
    assert slot_holds("fetch-pick-place") == {"grasp": "holding"} and slot_holds("minigrid-om-1dlh") == {}
    assert audit_path(run).ok  # the hold rule found through config.json
    with gzip.open(trace, "at") as fh:
        fh.write(json.dumps(_slot_event("autofired", "se", nothing)) + "\n")
    bad = audit_path(run).traces[0]
    assert bad.illegal_firings == 1 and not bad.ok
    sl = tmp_path / "trace_sl_targets.jsonl"  # SL: a start legal only through the grasp window is counted, not failed
    sl.write_text(json.dumps(_slot_event("fired", "sl", nothing)) + "\n"
                  + json.dumps(_slot_event("illegal", "sl", nothing, legal=False)) + "\n")
    a = audit_trace(sl, holds={"grasp": "holding"})
    assert a.ok and a.window_only == 1 and a.illegal_firings == 1


def test_every_committed_trace_has_no_illegal_sv_or_se_firing_and_matches_its_eval_file():
    results = REPO / "benchmarks" / "results"
    if not any(results.rglob("trace_*.jsonl.gz")):
        pytest.skip("no committed traces")
    report = audit_path(results)
    assert report.ok, report.format_text()
    t = report.totals()
    assert t["sv_illegal_firings"] == t["se_illegal_firings"] == 0 and t["sv_traces"] > 0 and t["se_traces"] > 0
    assert t["counts_checked"] == t["traces"] and t["counts_mismatched"] == 0
    assert np.isclose(sum(tr.events for tr in report.traces), t["events"])
