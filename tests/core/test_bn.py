import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from toys import PICKUP, key_door_bn

from precondrl import (
    BNValidationError,
    CycleError,
    InvalidActionError,
    PreconditionBN,
    Predicate,
    RuleSyntaxError,
    State,
    StructuralAction,
    Subgoal,
    UnknownNameError,
)


def _bn(**kw):
    base = dict(
        n_actions=3,
        states=[State("x", lambda o: o[..., 0])],
        predicates=[Predicate("p", ("x",), lambda x: x > 0), Predicate("q", ("x",), lambda x: x > 1)],
        subgoals=[Subgoal("g1", "p", latch=True), Subgoal("g2", "g1 & q")],
        structural=[StructuralAction("act", 2, "p & ~g2", serves="g2")],
    )
    base.update(kw)
    return PreconditionBN(**base)


def test_structure_defaults():
    bn = _bn()
    assert bn.navigation == (0, 1) and bn.structural_ids == (2,) and bn.inert == ()
    assert bn.kind_of(0) == "navigation" and bn.kind_of(2) == "structural"
    assert ("p", "g1") in bn.edges() and ("g2", "act") in bn.edges()


def test_cyclic_subgoals_raise():
    with pytest.raises(CycleError, match="g1 -> g2 -> g1|g2 -> g1 -> g2"):
        _bn(subgoals=[Subgoal("g1", "g2"), Subgoal("g2", "g1")])


def test_unknown_name_in_rule_suggests_fix():
    with pytest.raises(UnknownNameError, match=r"'pp'.*did you mean 'p'"):
        _bn(structural=[StructuralAction("act", 2, "pp & q")])


def test_unknown_parent_state():
    with pytest.raises(UnknownNameError, match="not a state"):
        _bn(predicates=[Predicate("p", ("y",), lambda y: y)])


def test_malformed_rule_expression():
    with pytest.raises(RuleSyntaxError):
        _bn(structural=[StructuralAction("act", 2, "p & | q")])


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(structural=[StructuralAction("act", 7, "p")]), "out of range"),
        (dict(navigation=(0, 2)), "both navigation and structural"),
        (dict(navigation=()), "no navigation action"),
        (dict(structural=[]), "no structural action"),
        (dict(structural=[StructuralAction("act", 2, None)]), "has no rule"),  # type: ignore[arg-type]
        (dict(structural=[StructuralAction("p", 2, "q")]), "declared twice"),
        (dict(structural=[StructuralAction("act", 2, "p", serves="nope")]), "not a subgoal"),
        (dict(noop_action=2), "structural"),
        (dict(n_actions=0), "positive"),
        (dict(predicates=[Predicate("p", "x", lambda x: x)]), "tuple of state names"),
        (dict(memo_key="x"), "memo_key must be a function"),
        (dict(memo_key=lambda o: o.tobytes(), states=[State("x", lambda env: env.x, source="env")]), "memo_key sees only"),
    ],
)
def test_bad_bns_raise_typed_errors(kw, match):
    with pytest.raises(BNValidationError, match=match):
        _bn(**kw)


def test_memo_key_skips_the_state_reads_on_a_hit():
    reads = []
    bn = _bn(states=[State("x", lambda o: reads.append(1) or o[..., 0])], memo_key=lambda o: o.tobytes())
    a = bn.evaluate(np.array([2.0]))
    b = bn.evaluate(np.array([2.0]))
    assert a is b and len(reads) == 1 and a.values() == {"p": True, "q": True, "g1": True, "g2": True}


def test_a_predicate_runs_once_per_value_of_its_parents():
    calls = []
    bn = _bn(
        states=[State("x", lambda o: o[..., 0]), State("y", lambda o: o[..., 1])],
        predicates=[Predicate("p", ("x",), lambda x: calls.append("p") or x > 0),
                    Predicate("q", ("x", "y"), lambda x, y: calls.append("q") or x + y > 1)],
    )
    # the states (x, y) change each time, p's parent x twice only
    seen = [bn.evaluate(np.array([x, y])).values() for x, y in [(1.0, 0.0), (1.0, 1.0), (0.0, 5.0), (1.0, 0.0)]]
    assert seen[1] == {"p": True, "q": True, "g1": True, "g2": True} and seen[2]["q"] and not seen[2]["p"]
    assert seen[0] == seen[3] == {"p": True, "q": False, "g1": True, "g2": False}
    assert calls.count("p") == 2 and calls.count("q") == 3


def test_latching_and_active_subgoal():
    bn = _bn()
    tr = bn.new_tracker()
    ev = bn.evaluate(np.array([1.0]), tracker=tr)  # p true -> g1 latches
    assert ev.values()["g1"] and ev.active_subgoal_name == "g2" and ev.legal.tolist() == [True]
    ev = bn.evaluate(np.array([0.0]), tracker=tr)  # p false now, g1 stays latched
    assert ev.values()["g1"] and not ev.values()["p"]
    ev = bn.evaluate(np.array([0.0]))  # no tracker: nothing latches
    assert not ev.values()["g1"] and ev.active_subgoal_name == "g1"
    tr.reset()
    assert not bn.evaluate(np.array([0.0]), tracker=tr).values()["g1"]


def test_mask_and_explain():
    bn = key_door_bn()
    obs = np.array([2 / 7, 0, 0], np.float32)
    ev = bn.evaluate(obs)
    assert ev.action_mask.tolist() == [True, True, True, False, False]
    text = str(bn.explain(3, obs))
    assert "ILLEGAL" in text and "at_door=F" in text and "toggle_door" in text
    assert bn.explain(2, obs).legal and "navigation" in str(bn.explain(0, obs))
    with pytest.raises(InvalidActionError, match="out of range"):
        bn.explain(9, obs)
    with pytest.raises(InvalidActionError, match="not an integer action id"):
        bn.check_action(1.5)
    with pytest.raises(InvalidActionError, match="not an integer action id"):
        bn.check_action("1")


def test_fire_when_narrows_what_the_gates_fire_not_what_is_legal():
    bn = key_door_bn(pickup_fire_when="door_open")
    at_key = np.array([2 / 7, 0, 0], np.float32)
    ev = bn.evaluate(at_key)
    assert ev.legal.tolist() == [True, False] and ev.fireable.tolist() == [False, False]
    assert ev.action_mask[PICKUP]  # legality (masks, blocking) is the rule alone
    assert bn.evaluate(np.array([2 / 7, 0, 1], np.float32)).fireable.tolist() == [True, False]
    assert key_door_bn().evaluate(at_key).fireable.tolist() == [True, False]  # no fire_when: fireable = legal
    assert "fires on its own only when 'door_open', which is false" in str(bn.explain(PICKUP, at_key))
    assert bn.spec()["structural"]["pickup_key"]["fire_when"] == "door_open"
    assert ("door_open", "pickup_key") in bn.edges()
    with pytest.raises(UnknownNameError, match=r"fire_when 'door_opn'.*did you mean 'door_open'"):
        key_door_bn(pickup_fire_when="door_opn")


def test_explain_sees_latches_through_a_tracker_without_advancing_it():
    bn = key_door_bn()
    tracker = bn.new_tracker()
    bn.evaluate(np.array([0, 1, 0], np.float32), tracker=tracker)  # the key was held once: key_held latches
    later = np.array([0, 0, 0], np.float32)
    assert bn.explain(0, later).active_subgoal == "key_held"  # a bare observation knows no history
    assert bn.explain(0, later, tracker=tracker).active_subgoal == "door_opened"
    before = tracker.latched.copy()
    bn.explain(0, np.array([0, 1, 1], np.float32), tracker=tracker)
    assert (tracker.latched == before).all()


def test_to_dot_and_render(tmp_path):
    bn = key_door_bn()
    dot = bn.to_dot()
    assert '"at_key" -> "pickup_key"' in dot and "style=dashed" in dot
    out = bn.render(str(tmp_path / "bn.png"))
    assert (tmp_path / "bn.png").stat().st_size > 1000 and out.endswith("bn.png")
    with pytest.raises(ValueError, match=".png"):
        bn.render(str(tmp_path / "bn.txt"))


# ---------------------------------------------------------------- random BNs (shared with placement tests)
@st.composite
def random_bn(draw):
    k = draw(st.integers(1, 5))
    names = [f"p{j}" for j in range(k)]
    m = draw(st.integers(0, 3))

    def expr(pool):
        leaf = st.sampled_from(pool)
        e = st.recursive(leaf, lambda kids: st.one_of(
            kids.map(lambda a: f"~{a}"),
            st.tuples(kids, kids).map(lambda t: f"({t[0]} & {t[1]})"),
            st.tuples(kids, kids).map(lambda t: f"({t[0]} | {t[1]})")), max_leaves=4)
        return draw(e)

    subgoals = []
    for i in range(m):
        subgoals.append(Subgoal(f"g{i}", expr(names + [f"g{j}" for j in range(i)]), latch=draw(st.booleans())))
    pool = names + [g.name for g in subgoals]
    n_actions = draw(st.integers(2, 6))
    n_struct = draw(st.integers(1, 4))
    ids = [draw(st.integers(1, n_actions - 1)) for _ in range(n_struct)]
    structural = [
        StructuralAction(f"s{i}", ids[i], expr(pool), serves=draw(st.sampled_from([None] + [g.name for g in subgoals])),
                         fire_when=expr(pool) if draw(st.booleans()) else None)
        for i in range(n_struct)
    ]
    nav = [a for a in range(n_actions) if a not in ids]
    noop = None
    if len(nav) > 1 and draw(st.booleans()):
        noop = nav.pop()
    bn = PreconditionBN(
        n_actions=n_actions,
        states=[State("bits", lambda o: np.asarray(o)[..., :k])],
        predicates=[Predicate(n, ("bits",), (lambda j: lambda b: b[..., j] > 0)(j)) for j, n in enumerate(names)],
        subgoals=subgoals,
        structural=structural,
        navigation=nav,
        noop_action=noop,
    )
    return bn


@settings(max_examples=60, deadline=None)
@given(random_bn(), st.data())
def test_batched_and_single_evaluation_agree(bn, data):
    n = data.draw(st.integers(1, 8))
    steps = data.draw(st.integers(1, 4))
    rng = np.random.default_rng(data.draw(st.integers(0, 10**6)))
    batch_tracker = bn.new_tracker(n)
    trackers = [bn.new_tracker() for _ in range(n)]
    for _ in range(steps):
        obs = rng.integers(0, 2, size=(n, 5))
        be = bn.evaluate_batch(obs, tracker=batch_tracker)
        for i in range(n):
            ev = bn.evaluate(obs[i], tracker=trackers[i])
            assert be.predicates[i].tolist() == ev.predicates.tolist()
            assert be.subgoals[i].tolist() == ev.subgoals.tolist()
            assert be.legal[i].tolist() == ev.legal.tolist()
            assert be.fireable[i].tolist() == ev.fireable.tolist()
            assert not (ev.fireable & ~ev.legal).any()
            assert int(be.active_subgoal[i]) == ev.active_subgoal
            assert be.action_mask[i].tolist() == ev.action_mask.tolist()
            assert ev.action_mask[list(bn.navigation)].all()  # a mask is never empty
