import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from precondrl import RuleSyntaxError, parse_rule
from precondrl.core.rules import And, Not, Or, Var

NAMES = ["a", "b", "c", "d"]


def test_parse_precedence_and_print():
    r = parse_rule("a & ~b | c")
    assert isinstance(r, Or) and isinstance(r.children[0], And)
    assert str(r) == "a & ~b | c"
    assert str(parse_rule("a & (b | c)")) == "a & (b | c)"
    assert str(parse_rule("not (a or b) and c")) == "~(a | b) & c"


def test_evaluate_and_literals():
    r = parse_rule("fingers_open & ~holding & reached")
    v = {"fingers_open": True, "holding": False, "reached": False}
    assert r.evaluate(v) is False
    assert r.literals(v) == [("fingers_open", True), ("holding", False), ("reached", False)]
    assert r.names() == {"fingers_open", "holding", "reached"}
    assert parse_rule("true").evaluate({}) and not parse_rule("false").evaluate({})


@pytest.mark.parametrize("bad", ["", "a &", "a & & b", "(a | b", "a b", "a $ b", ")", "~", "a | ()"])
def test_malformed_rules_raise_with_position(bad):
    with pytest.raises(RuleSyntaxError) as e:
        parse_rule(bad)
    assert repr(bad) in str(e.value)


def test_non_string_rule_raises():
    with pytest.raises(RuleSyntaxError):
        parse_rule(3)  # type: ignore[arg-type]


def _expr():
    leaf = st.sampled_from(NAMES).map(Var)
    return st.recursive(
        leaf,
        lambda kids: st.one_of(
            kids.map(Not),
            st.lists(kids, min_size=2, max_size=3).map(lambda c: And(tuple(c))),
            st.lists(kids, min_size=2, max_size=3).map(lambda c: Or(tuple(c))),
        ),
        max_leaves=8,
    )


@settings(max_examples=200, deadline=None)
@given(_expr(), st.lists(st.lists(st.booleans(), min_size=4, max_size=4), min_size=1, max_size=16))
def test_single_compiled_batch_and_reparsed_agree(rule, rows):
    index = {n: i for i, n in enumerate(NAMES)}
    bits = np.array(rows, dtype=bool)
    batch = rule.evaluate_batch(bits, index)
    compiled = rule.compile(index)
    reparsed = parse_rule(str(rule))
    for i, row in enumerate(rows):
        values = dict(zip(NAMES, row, strict=True))
        assert rule.evaluate(values) == bool(batch[i]) == compiled(row) == reparsed.evaluate(values)
