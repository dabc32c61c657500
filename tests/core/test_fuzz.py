"""Bad input, fuzzed: rule strings and BN specs raise only precondrl's typed errors, never another exception.

Each test counts the cases hypothesis tried and prints the count (``pytest -s``); together the rule and
spec fuzzers try at least 10,000 cases. Run one with more examples by raising ``SCALE``
(``PRECONDRL_FUZZ_SCALE=10 pytest tests/core/test_fuzz.py -s``).
"""

from __future__ import annotations

import os
import random
import re
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from toys import key_door_bn

from precondrl import PreconditionBN, Predicate, State, StructuralAction, Subgoal
from precondrl.core.bn import MAX_ACTIONS, BatchEvaluation, Evaluation
from precondrl.core.errors import (
    BNValidationError,
    ObservationError,
    ObservationLayoutError,
    PrecondError,
    RuleSyntaxError,
)
from precondrl.core.rules import MAX_DEPTH, And, Const, Not, Or, Rule, Var, parse_rule
from precondrl.core.spec import is_int as _is_int

SCALE = float(os.environ.get("PRECONDRL_FUZZ_SCALE", "1"))
PER_EXAMPLE = 2  # cases checked per hypothesis example (halves hypothesis's own cost per case; rule strings: 4)
N_RULES, N_TREES, N_SPECS, N_OBS = (int(n * SCALE) for n in (6000, 1000, 4000, 600))
TARGET = 10_000  # rule and spec cases together (issue 38)
assert N_RULES + N_TREES + N_SPECS >= TARGET * min(SCALE, 1)

# random locally (it found the memo's dtype collision), fixed under CI (the "ci" profile of conftest.py)
FUZZ = settings(deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])
COUNTS: dict[str, int] = {}


def _report(name: str, n: int, target: int, t0: float, **extra: int) -> None:
    COUNTS[name] = n
    more = "".join(f", {k} {v}" for k, v in extra.items())
    print(f"\n[fuzz] {name}: {n} generated cases tried{more}; {time.process_time() - t0:.1f} s CPU "
          f"(rule+spec cases so far: {sum(v for k, v in COUNTS.items() if k != 'observations')})")
    assert n >= target, f"{name}: only {n} of {target} cases ran"


# ------------------------------------------------------------------------------------------- rules
NAMES = ["a", "b", "holding", "g1", "front_is_key", "x.y", "_u", "A1"]
TOKENS = NAMES + ["&", "|", "~", "!", "(", ")", "and", "or", "not", "AND", "Not", "true", "false", "TRUE",
                  "", " ", "\t", "\n", "$", "&&", "||", "==", "1", "1a", "é", "ß", "\u00a0", "\u2028", "\x00",
                  "😀", ",", ";", "'", '"', "\\", "a-b", "λ"]


@st.composite
def _near_miss(draw: Any) -> str:
    """A short grammar-shaped string, each token hypothesis's choice: tokens joined by (sometimes no) whitespace."""
    toks = draw(st.lists(st.sampled_from(TOKENS), max_size=8))
    return "".join(t + draw(st.sampled_from(["", " ", "\t"])) for t in toks)


def _token_soup(seed: int) -> str:
    """A longer grammar-shaped string from a hypothesis-drawn seed (cheaper than drawing each token)."""
    rng = random.Random(seed)
    toks = rng.choices(TOKENS, k=rng.randint(0, 40))
    return "".join(t + rng.choice(["", " ", "  ", "\t"]) for t in toks)


def _balanced(seed: int) -> str:
    """A well-formed rule with one token perhaps dropped, doubled or swapped (off-by-one near misses)."""
    rng = random.Random(seed)

    def expr(d: int) -> list[str]:
        if d > 4 or rng.random() < 0.3:
            return [rng.choice(["~", ""]) + rng.choice(NAMES[:5] + ["true", "false"])]
        op = rng.choice(["&", "|", "and", "or"])
        return ["(", *expr(d + 1), op, *expr(d + 1), ")"] if rng.random() < 0.5 else [*expr(d + 1), op, *expr(d + 1)]

    toks = expr(0)
    i = rng.randrange(len(toks))
    edit = rng.choice(["none", "drop", "double", "swap"])
    if edit == "drop":
        del toks[i]
    elif edit == "double":
        toks.insert(i, toks[i])
    elif edit == "swap" and i + 1 < len(toks):
        toks[i], toks[i + 1] = toks[i + 1], toks[i]
    return " ".join(toks)


@st.composite
def _deep(draw: Any) -> str:
    """Deep nesting around and beyond MAX_DEPTH (recursion), balanced or not."""
    depth = draw(st.one_of(st.integers(0, MAX_DEPTH + 3), st.integers(300, 1500)))  # 1000 frames: RecursionError
    kind = draw(st.sampled_from(["paren", "not", "mixed", "open", "close", "notparen"]))
    leaf = draw(st.sampled_from(["a", "a & b", "", "~a", "true"]))
    if kind == "paren":
        return "(" * depth + leaf + ")" * depth
    if kind == "not":
        return "~" * depth + leaf
    if kind == "mixed":
        return "~(" * depth + leaf + ")" * depth
    if kind == "notparen":
        return "".join(random.Random(depth).choices(["~", "(", "!", "not "], k=depth % 90)) + leaf
    if kind == "open":
        return "(" * depth + leaf
    return leaf + ")" * depth


@st.composite
def _long(draw: Any) -> str:
    n = draw(st.integers(0, 300))  # longer ones: test_deep_rules_...
    op = draw(st.sampled_from([" & ", " | ", "&", " and ", " or "]))
    tail = draw(st.sampled_from(["", " &", " $", ")", "b"]))
    return op.join(["a"] * n) + tail


RULE_TEXT = st.one_of(
    st.text(max_size=60),
    st.text(st.characters(codec="utf-8"), max_size=100),
    st.text(st.characters(min_codepoint=0, max_codepoint=0x10FFFF, exclude_categories=()), max_size=40),  # surrogates
    st.text(st.sampled_from(" \t\n\r\x0b\x0c\u00a0\u3000"), max_size=10),  # whitespace only
    _near_miss(),
    st.integers(0, 2**64).map(_token_soup),
    st.integers(0, 2**64).map(_balanced),
    _deep(),
    _long(),
)


def _exercise(rule: Rule) -> None:
    """Every walk of a parsed tree works (depth is bounded); its printed form parses back to the same rule."""
    names = sorted(rule.names())
    index = {n: i for i, n in enumerate(names)}
    values = dict.fromkeys(names, True)
    rule.compile(index)([True] * len(names))
    rule.evaluate_batch(np.ones((2, len(names)), dtype=bool), index)
    rule.evaluate(values)
    rule.literals(values)
    reparsed = parse_rule(str(rule))  # a hand-built tree may print differently (And of one child), never mean so
    assert str(parse_rule(str(reparsed))) == str(reparsed)
    for row in (np.zeros(len(names), bool), np.ones(len(names), bool), np.arange(len(names)) % 2 == 0):
        v = dict(zip(names, row.tolist(), strict=True))
        assert reparsed.evaluate(v) == rule.evaluate(v)


def _column_ok(text: str, err: RuleSyntaxError) -> bool:
    m = re.search(r"column (\d+)", str(err))
    return m is not None and 0 <= int(m.group(1)) <= len(text)


@pytest.mark.expensive
def test_fuzzed_rule_strings_parse_or_raise_rule_syntax_error_with_the_column() -> None:
    seen = {"n": 0, "parsed": 0}
    t0 = time.process_time()

    @settings(FUZZ, max_examples=N_RULES // (2 * PER_EXAMPLE))
    @given(st.lists(RULE_TEXT, min_size=2 * PER_EXAMPLE, max_size=2 * PER_EXAMPLE))
    def check(texts: list[str]) -> None:
        for text in texts:
            seen["n"] += 1
            try:
                rule = parse_rule(text)
            except RuleSyntaxError as e:  # any other exception fails the test
                assert _column_ok(text, e), str(e)
                continue
            seen["parsed"] += 1
            _exercise(rule)
            assert str(parse_rule(str(rule))) == str(rule)

    check()
    _report("rule strings", seen["n"], N_RULES, t0, parsed=seen["parsed"])


def test_deep_rules_fail_at_the_limit_not_with_recursion_error() -> None:
    assert isinstance(parse_rule("~" * MAX_DEPTH + "a"), Not)
    for text in ("~" * (MAX_DEPTH + 1) + "a", "(" * 20_000 + "a" + ")" * 20_000, "~" * 20_000):
        with pytest.raises(RuleSyntaxError, match="nesting deeper than"):
            parse_rule(text)
    long = " & ".join(["a", "~b"] * 5_000)  # long but flat: fine
    assert len(parse_rule(long).names()) == 2
    with pytest.raises(RuleSyntaxError, match=f"column {len(long) + 1}"):
        parse_rule(long + " $")
    worst = "a"  # two tree levels (an '|' over an '&') per parenthesis: the deepest tree the limit allows
    for _ in range(MAX_DEPTH):
        worst = f"({worst} & b | c) & d | e"
    rule = parse_rule(worst)
    limit = sys.getrecursionlimit()
    try:  # the limit leaves room: that rule still evaluates under a recursion limit of 800 (Python's is 1000)
        sys.setrecursionlimit(800)
        _exercise(rule)
    finally:
        sys.setrecursionlimit(limit)


_BAD_LEAVES = st.sampled_from([Var(5), Var(""), Var("and"), Var("a b"), Var(None), Const(1), Const("yes"),  # type: ignore[arg-type]
                               And(()), Or(()), Not("a"), And((Var("a"), "b")), Or([Var("a")]), Rule()])  # type: ignore[arg-type]


def _trees() -> st.SearchStrategy[Rule]:
    leaf = st.one_of(st.sampled_from(NAMES[:5]).map(Var), st.booleans().map(Const), _BAD_LEAVES)
    small = st.recursive(leaf, lambda kids: st.one_of(
        kids.map(Not),
        st.lists(kids, min_size=1, max_size=3).map(lambda c: And(tuple(c))),
        st.lists(kids, min_size=1, max_size=3).map(lambda c: Or(tuple(c))),
    ), max_leaves=10)

    def chain(args: tuple[Rule, int]) -> Rule:
        node, depth = args
        for _ in range(depth):
            node = Not(node)
        return node

    return st.one_of(small, st.tuples(small, st.integers(0, 2 * MAX_DEPTH + 10)).map(chain),
                     st.tuples(small, st.integers(0, 300)).map(chain))


@pytest.mark.expensive
def test_fuzzed_rule_trees_are_validated_or_raise_rule_syntax_error() -> None:
    seen = {"n": 0, "ok": 0}
    t0 = time.process_time()

    @settings(FUZZ, max_examples=N_TREES // PER_EXAMPLE)
    @given(st.lists(_trees(), min_size=PER_EXAMPLE, max_size=PER_EXAMPLE))
    def check(trees: list[Rule]) -> None:
        for tree in trees:
            seen["n"] += 1
            try:
                rule = parse_rule(tree)
            except RuleSyntaxError:
                continue
            seen["ok"] += 1
            _exercise(rule)

    check()
    _report("rule trees", seen["n"], N_TREES, t0, valid=seen["ok"])


# ---------------------------------------------------------------------------------------- BN specs
def _nan_state(o: Any) -> Any:
    return o[..., 0] * np.nan


def _raise_state(o: Any) -> Any:
    raise RuntimeError("a state that always fails")


GOOD_STATE_FNS: list[Any] = [lambda o: o[..., 0], lambda o: o[..., 1:3], lambda o: np.rint(o[..., 0] * 7)]
BAD_STATE_FNS: list[Any] = [lambda o: o[..., 9], _nan_state, _raise_state, lambda o: [1, 2], lambda o: "text",
                            lambda o: None, lambda o: {"a": 1}, 3, None, "fn"]
GOOD_PRED_FNS: list[Any] = [lambda *v: np.all(v[0] > 0.5) if v else True, lambda *v: True]
BAD_PRED_FNS: list[Any] = [lambda *v: np.ones(4, bool), lambda *v: "yes", lambda *v: None, lambda *v: 1 / 0,
                           lambda *v: v[0][..., 5], lambda *v: [True, False], 1, None]
BAD_NAMES: list[Any] = ["", "1a", "a b", "and", "True", "NOT", "é", "a.b", "x-y", " x", 5, None, b"x", ("x",)]
BAD_INTS: list[Any] = [0, -1, 1.0, 2.5, None, True, False, np.int64(5), np.bool_(True), "5", np.float64(3),
                       float("nan"), float("inf"), 10**20, -(10**20), 1 << 21, [2], (), np.array(2), 1 + 0j]
BAD_SEQ: list[Any] = [None, 5, "abc", b"ab", 1.5, object(), [1, 2], {"a": 1}]
BAD_RULES = st.one_of(RULE_TEXT, _trees(), st.sampled_from([None, 5, "", "unknown", "pp & ~", Var("nope"), b"a"]))


def _valid_spec(rng: random.Random) -> dict[str, Any]:
    """A well-formed BN: unique names, acyclic subgoals, action 0 navigation."""
    n = rng.randint(2, 8)
    states = [State(f"s{i}", rng.choice(GOOD_STATE_FNS)) for i in range(rng.randint(1, 3))]
    preds = [Predicate(f"p{i}", tuple(rng.choices([s.name for s in states], k=rng.randint(0, 2))),
                       rng.choice(GOOD_PRED_FNS)) for i in range(rng.randint(1, 3))]
    known = [p.name for p in preds]

    def rule() -> str:
        names = rng.choices(known, k=rng.randint(1, 3))
        return "".join(rng.choice(["", "~"]) + v + rng.choice([" & ", " | "]) for v in names[:-1]) + names[-1]

    subgoals = []
    for i in range(rng.randint(0, 3)):
        subgoals.append(Subgoal(f"g{i}", rule(), rng.random() < 0.5))
        known.append(f"g{i}")
    structural = [StructuralAction(f"a{i}", rng.randint(1, n - 1), rule(),
                                   rng.choice([None] + [g.name for g in subgoals]), "",
                                   rng.choice([None, rule()]), rng.choice([None, rule()]))
                  for i in range(rng.randint(1, 3))]
    spec: dict[str, Any] = dict(n_actions=n, states=states, predicates=preds, subgoals=subgoals, structural=structural)
    struct_ids = {sa.action for sa in structural}
    free = [a for a in range(n) if a not in struct_ids]
    if rng.random() < 0.5:
        spec["navigation"] = tuple(rng.sample(free, rng.randint(1, len(free))))
    if rng.random() < 0.5:
        spec["noop_action"] = rng.choice(free)
    if rng.random() < 0.5:
        spec["action_names"] = [f"act{i}" for i in range(n)]
    if rng.random() < 0.5:
        spec["memo_key"] = lambda o: np.asarray(o).tobytes()
    return spec


def _nodes(spec: dict[str, Any], key: str | None = None) -> list[tuple[str, int, Any]]:
    """The spec's nodes (of node lists an earlier mutation left intact: never consume an iterator)."""
    return [(k, i, node) for k in ("states", "predicates", "subgoals", "structural")
            if (key is None or k == key) and isinstance(spec[k], list | tuple)
            for i, node in enumerate(spec[k]) if isinstance(node, State | Predicate | Subgoal | StructuralAction)]


NODE_FIELDS: dict[str, tuple[str | None, str, list[Any]]] = {  # mutation -> (node list or any, field, bad values)
    "name": (None, "name", BAD_NAMES),
    "doc": (None, "doc", [None, 3, b"doc"]),
    "state_fn": ("states", "fn", BAD_STATE_FNS),
    "state_source": ("states", "source", ["env", "ENV", "", 3, None, ["obs"]]),
    "parents": ("predicates", "parents", ["s0", None, 5, ["s0"], (5,), ("zz",), {"s0"}, (["s0"],), ("s0", "s0"),
                                          ("p0",), "iter"]),
    "pred_fn": ("predicates", "fn", BAD_PRED_FNS),
    "latch": ("subgoals", "latch", ["yes", None, 1, 0.0, np.True_, [True]]),
    "action": ("structural", "action", BAD_INTS + list(range(-3, 12))),
    "serves": ("structural", "serves", ["unknown", "p0", "s0", 5, ["g0"], "", "g0"]),
    "rule": ("subgoals", "rule", ["hypothesis"]),
    "struct_rule": ("structural", "rule", ["hypothesis"]),
    "fire_when": ("structural", "fire_when", ["hypothesis"]),
    "effect": ("structural", "effect", ["hypothesis"]),
}
SPEC_FIELDS: dict[str, list[Any]] = {
    "n_actions": BAD_INTS + [1, 2, 300, MAX_ACTIONS + 1],
    "noop_action": BAD_INTS + list(range(-2, 10)),
    "memo_key": ["key", 5, [len], lambda o: [1], lambda o: o["image"]],
    "name": [5, None, b"toy", ["toy"]],
}
MUTATIONS = [*NODE_FIELDS, "rule", "rule", "duplicate", "cycle", "env_state", "navigation", "action_names",
             "node_list", *(f"spec.{k}" for k in SPEC_FIELDS)]


def _mutate(draw: Any, rng: random.Random, spec: dict[str, Any]) -> str:
    """Break one thing in ``spec`` (in place); return what was broken ("none": nothing could be)."""
    kind = rng.choice(MUTATIONS)
    n = spec["n_actions"] if _is_int(spec["n_actions"]) and 1 <= spec["n_actions"] <= 16 else 4  # sizes lists below
    if kind in NODE_FIELDS:
        where, field, bad = NODE_FIELDS[kind]
        nodes = _nodes(spec, where)
        if not nodes:
            return "none"
        key, i, node = rng.choice(nodes)
        if not hasattr(node, field):
            return "none"
        value = rng.choice(bad)
        value = draw(BAD_RULES) if value == "hypothesis" else iter(("s0",)) if value == "iter" else value
        spec[key] = [*spec[key][:i], replace(node, **{field: value}), *spec[key][i + 1:]]
    elif kind == "duplicate" or kind == "env_state":
        nodes = [x for x in _nodes(spec, None if kind == "duplicate" else "states")
                 if kind == "duplicate" or isinstance(x[2], State)]
        if not nodes:
            return "none"
        key, i, node = rng.choice(nodes)
        new = (replace(node, name=rng.choice(nodes)[2].name) if kind == "duplicate"
               else replace(node, source="env", fn=lambda env: 0.0))
        spec[key] = [*spec[key][:i], new, *spec[key][i + 1:]]
    elif kind == "cycle":
        g = spec["subgoals"]
        if not isinstance(g, list | tuple) or not g or not all(isinstance(x, Subgoal) and isinstance(x.rule, str)
                                                                 for x in g):
            return "none"
        g = list(g)
        j = rng.randrange(len(g))
        k = rng.randrange(j, len(g))
        g[j] = replace(g[j], rule=f"{g[k].name} & ({g[j].rule})")  # with k's rule reading j: a cycle
        g[k] = replace(g[k], rule=f"({g[k].rule}) | {g[j].name}")
        spec["subgoals"] = g
    elif kind == "navigation":
        spec["navigation"] = rng.choice([
            tuple(rng.randint(-1, n + 1) for _ in range(rng.randint(0, 4))),
            [rng.choice(BAD_INTS) for _ in range(rng.randint(1, 2))],
            rng.choice(BAD_SEQ + [np.arange(2), np.arange(2.0), (0, 0), ()]),
        ])
    elif kind == "action_names":
        spec["action_names"] = rng.choice([[rng.choice(["l", "r"]) for _ in range(rng.randint(0, n + 2))],
                                           [rng.choice(["l", 5, None]) for _ in range(n)], rng.choice(BAD_SEQ)])
    elif kind == "node_list":
        nodes = _nodes(spec)
        key = rng.choice(["states", "predicates", "subgoals", "structural"])
        options: list[Any] = [*BAD_SEQ, [], [n for _, _, n in nodes]]
        if isinstance(spec[key], list | tuple):
            options += [iter(spec[key]), tuple(spec[key]), list(spec[key]) * 2]
            options += [spec[key][0]] if spec[key] else []
        spec[key] = rng.choice(options)
    else:
        field = kind.removeprefix("spec.")
        spec[field] = rng.choice(SPEC_FIELDS[field])
    return kind


@st.composite
def bn_specs(draw: Any) -> list[tuple[dict[str, Any], list[str]]]:
    """PER_EXAMPLE PreconditionBN keyword arguments, each a valid spec with 0 to 3 things broken.

    The specs' skeletons come from a seeded ``random.Random`` (drawing every choice through hypothesis
    costs several times as much per case); the broken rules are hypothesis's own text.
    """
    rng = random.Random(draw(st.integers(0, 2**64)))
    out = []
    for _ in range(PER_EXAMPLE):
        spec = _valid_spec(rng)
        out.append((spec, [_mutate(draw, rng, spec) for _ in range(rng.choice([0, 1, 1, 1, 2, 2, 3]))]))
    return out


def _use(bn: PreconditionBN) -> None:
    """A BN that constructed evaluates, or raises a typed error (a state read from a bad fn, say)."""
    bn.spec()
    bn.edges()
    for obs in (np.array([0.6, 1.0, 0.0]), np.zeros(2), np.array([np.nan, 0.0, 0.0])):
        try:
            assert isinstance(bn.evaluate(obs, tracker=bn.new_tracker()), Evaluation)
            bn.explain(bn.navigation[0], obs)
        except PrecondError:
            pass
    try:
        assert isinstance(bn.evaluate_batch(np.zeros((2, 3)), tracker=bn.new_tracker(2)), BatchEvaluation)
    except PrecondError:
        pass


@pytest.mark.expensive
def test_fuzzed_bn_specs_construct_or_raise_bn_validation_errors() -> None:
    seen = {"n": 0, "built": 0, "unbroken": 0}
    t0 = time.process_time()

    @settings(FUZZ, max_examples=N_SPECS // PER_EXAMPLE)
    @given(bn_specs())
    def check(cases: list[tuple[dict[str, Any], list[str]]]) -> None:
        for spec, broken in cases:
            seen["n"] += 1
            clean = all(b == "none" for b in broken)
            seen["unbroken"] += clean
            try:
                bn = PreconditionBN(**spec)
            except BNValidationError as e:  # any other exception fails the test
                assert not clean, f"a valid spec was refused: {e}"
                assert str(e)
                continue
            seen["built"] += 1
            _use(bn)

    check()
    _report("BN specs", seen["n"], N_SPECS, t0, built=seen["built"], unbroken=seen["unbroken"])
    assert seen["built"] >= seen["n"] // 10, "the generator should also build valid BNs"


def _base(**kw: Any) -> dict[str, Any]:
    spec: dict[str, Any] = dict(
        n_actions=4,
        states=[State("x", lambda o: o[..., 0])],
        predicates=[Predicate("p", ("x",), lambda x: x > 0)],
        subgoals=[Subgoal("g1", "p", latch=True)],
        structural=[StructuralAction("act", 2, "p & ~g1", serves="g1")],
    )
    spec.update(kw)
    return spec


@pytest.mark.parametrize("kw, match", [
    (dict(n_actions=True), "n_actions must be a positive int"),
    (dict(n_actions=4.0), "n_actions must be a positive int"),
    (dict(n_actions=None), "n_actions must be a positive int"),
    (dict(states=None), "states must be a list of State"),
    (dict(states=State("x", lambda o: o)), "states must be a list of State"),
    (dict(predicates=["p"]), r"predicates\[0\] must be a Predicate"),
    (dict(predicates=[Predicate("p", None, lambda x: x)]), "parents must be a tuple"),  # type: ignore[arg-type]
    (dict(predicates=[Predicate("p", (5,), lambda x: x)]), "parent 5 must be a state name"),  # type: ignore[arg-type]
    (dict(predicates=[Predicate("p", ("x",), 3)]), "fn must be callable"),  # type: ignore[arg-type]
    (dict(states=[State("é", lambda o: o)]), "must be an identifier"),
    (dict(states=[State("true", lambda o: o)]), "must be an identifier"),
    (dict(states=[State("x", lambda o: o, source=["obs"])]), "source must be"),  # type: ignore[arg-type]
    (dict(subgoals=[Subgoal("g1", "p", latch="yes")]), "latch must be True or False"),  # type: ignore[arg-type]
    (dict(subgoals=[Subgoal("g1", "(" * 500 + "p")]), "subgoal 'g1': rule .*nesting deeper"),
    (dict(structural=[StructuralAction("act", True, "p")]), "action id True must be an int"),
    (dict(structural=[StructuralAction("act", 2.0, "p")]), "action id 2.0 must be an int"),  # type: ignore[arg-type]
    (dict(structural=[StructuralAction("act", 2, "p", serves=["g1"])]), "serves must be a subgoal name"),  # type: ignore[arg-type]
    (dict(structural=[StructuralAction("act", 2, "p & $")]), "structural action 'act': rule .*column 4"),
    (dict(structural=[StructuralAction("act", 2, "p", fire_when=5)]), "structural action 'act', fire_when: .*got int 5"),  # type: ignore[arg-type]
    (dict(structural=[StructuralAction("act", 2, And(()))]), "non-empty tuple"),
    (dict(navigation=3), "navigation must be a list"),
    (dict(navigation="01"), "navigation must be a list"),
    (dict(navigation=(0, 1.5)), "navigation action 1.5 must be an int"),
    (dict(navigation=(0, float("inf"))), "navigation action inf must be an int"),
    (dict(navigation=(True,)), "navigation action True must be an int"),
    (dict(noop_action=3.0), "noop_action 3.0 must be an int"),
    (dict(noop_action="3"), "noop_action '3' must be an int"),
    (dict(action_names="abcd"), "action_names must be a list"),
    (dict(action_names=("a", "b", "c", 4)), r"action_names\[3\] must be a string"),
    (dict(name=5), "name must be a string"),
])
def test_bad_bn_fields_raise_typed_errors_naming_the_value(kw: dict[str, Any], match: str) -> None:
    with pytest.raises(BNValidationError, match=match):
        PreconditionBN(**_base(**kw))


def test_a_long_subgoal_chain_and_its_cycle_need_no_recursion() -> None:
    n = 3000
    subgoals = [Subgoal(f"g{i}", f"g{i + 1}" if i + 1 < n else "p") for i in range(n)]
    bn = PreconditionBN(**_base(subgoals=subgoals, structural=[StructuralAction("act", 2, "p")]))
    assert bn.evaluate(np.array([1.0])).values()["g0"]
    subgoals[-1] = Subgoal(f"g{n - 1}", "g0")
    with pytest.raises(BNValidationError, match="cycle"):
        PreconditionBN(**_base(subgoals=subgoals, structural=[StructuralAction("act", 2, "p")]))


# ------------------------------------------------------------------------------------- observations
BAD_OBS: list[Any] = [None, "abc", b"abc", 3, 0.5, [0.1, 0.0, 0.0], {"a": 1}, object(), np.zeros(0), np.zeros(2),
                      np.array(1.0), np.zeros((2, 3)), np.zeros((3, 3, 3)), np.array(["a", "b", "c"]),
                      np.array([None, 0, 0]), np.array([1j, 0, 0]), np.array([np.nan, 0.0, 0.0]),
                      np.array([0.3, np.inf, 0.0]), np.array([0.3, 0.0, -np.inf], np.float32)]


def _obs_id(o: Any) -> str:
    return repr(o) if isinstance(o, str | bytes) else f"{type(o).__name__}{np.shape(o) if isinstance(o, np.ndarray) else ''}"


@pytest.mark.parametrize("obs", BAD_OBS, ids=_obs_id)
def test_bad_observations_raise_typed_errors_naming_the_state_and_value(obs: Any) -> None:
    bn = key_door_bn()
    with pytest.raises(ObservationError) as e:
        bn.evaluate(obs, tracker=bn.new_tracker())
    msg = str(e.value)
    assert re.search(r"(state|predicate) '(pos|inv|at_key|at_door|has_key|door_open)'", msg), msg
    if isinstance(obs, np.ndarray) and obs.dtype.kind == "f" and obs.shape == (3,):  # NaN / inf: which state, what value
        assert type(e.value) is ObservationError and "not finite" in msg and ("'pos'" in msg or "'inv'" in msg)
    good = np.array([2 / 7, 0, 0], np.float32)
    assert bn.evaluate(good).legal.tolist() == [True, False]  # nothing bad was memoised


@pytest.mark.parametrize("obs, n", [(np.zeros((2, 2)), None), (np.zeros((2, 3, 3)), None), (None, None),
                                    (np.array([[0.1, np.nan, 0.0]]), None), (np.zeros((2, 3)), 5),
                                    (np.zeros((2, 3)), -1), (np.zeros((2, 3)), 2.0), (np.array([["a", "b", "c"]]), None)])
def test_bad_batches_raise_typed_errors(obs: Any, n: Any) -> None:
    bn = key_door_bn()
    with pytest.raises(ObservationError):
        bn.evaluate_batch(obs, n=n)
    with pytest.raises(ObservationLayoutError, match=r"new_tracker\(2\)"):
        bn.evaluate_batch(np.zeros((2, 3)), tracker=bn.new_tracker(3))


_SHAPES = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)
_OBS = st.one_of(
    hnp.arrays(st.sampled_from([np.float64, np.float32, np.float16, np.complex64]), _SHAPES,
               elements=st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=16), st.integers(0, 3))),
    hnp.arrays(st.sampled_from([np.int64, np.uint8, np.int8]), _SHAPES, elements=st.integers(0, 100)),
    hnp.arrays(np.bool_, _SHAPES),
    hnp.arrays(st.sampled_from(["U2", "S2"]), _SHAPES),
    hnp.arrays(object, _SHAPES, elements=st.sampled_from([None, 1, 0.5, "a", float("nan"), (1,)])),
    hnp.arrays(np.float64, st.just((3,)), elements=st.floats(allow_nan=True, allow_infinity=True)),
    st.sampled_from(BAD_OBS),
    st.dictionaries(st.sampled_from(["image", "observation", "desired_goal", "achieved_goal", "direction"]),
                    hnp.arrays(st.sampled_from([np.uint8, np.float64]), hnp.array_shapes(max_dims=3, max_side=8)),
                    max_size=4),
)


def _domain_bns() -> list[PreconditionBN]:
    """The toy BN, ObstructedMaze's two (memo_key on a dict observation) and Fetch's (dict, float states)."""
    from precondrl.domains.fetch import make_bn as fetch_bn
    from precondrl.domains.obstructed_maze import make_bn as om_bn

    return [key_door_bn(), om_bn(), om_bn(drop_rule="local", drop_autofire="legal"), fetch_bn()]


@pytest.mark.expensive
def test_fuzzed_observations_evaluate_or_raise_observation_errors() -> None:
    bns = _domain_bns()
    seen = {"n": 0, "ok": 0}
    t0 = time.process_time()

    @settings(FUZZ, max_examples=N_OBS)
    @given(_OBS, st.integers(0, len(bns) - 1), st.booleans())
    def check(obs: Any, which: int, batch: bool) -> None:
        seen["n"] += 1
        bn = bns[which]
        try:
            if batch:
                bn.evaluate_batch(obs)
            else:
                bn.evaluate(obs, tracker=bn.new_tracker())
            seen["ok"] += 1
        except ObservationError:  # any other exception (even another PrecondError) fails the test
            return
        if which == 0 and not batch and isinstance(obs, np.ndarray) and obs.dtype.kind in "fc" and obs.shape == (3,):
            assert np.isfinite(obs).all() and obs.dtype.kind == "f", f"{obs!r} was evaluated"

    check()
    print(f"\n[fuzz] observations: {seen['n']} generated cases tried, {seen['ok']} evaluated; "
          f"{time.process_time() - t0:.1f} s CPU")
    COUNTS["observations"] = seen["n"]
    # Hypothesis discards generation overruns (data_too_large) without calling the test, so a run may make a
    # few calls fewer than max_examples
    assert seen["n"] >= 0.9 * N_OBS
