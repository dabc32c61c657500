"""The BN's memo (EvalCache) agrees with the reference evaluation, with exact keys and one size limit."""

import numpy as np
import pytest
from toys import BitsEnv, KeyDoorLine, key_door_bn

from precondrl import BNValidationError, PreconditionBN, Predicate, State, StructuralAction, Subgoal
from precondrl.core.errors import ObservationLayoutError
from precondrl.core.memo import TABLES, EvalCache


def _same(ev, ref):
    """Every field of two evaluations agrees (the key too: it identifies the BN state)."""
    assert ev.predicates.tolist() == ref.predicates.tolist() and ev.subgoals.tolist() == ref.subgoals.tolist()
    assert ev.legal.tolist() == ref.legal.tolist() and ev.fireable.tolist() == ref.fireable.tolist()
    assert ev.active_subgoal == ref.active_subgoal and ev.key == ref.key
    assert ev.action_mask.tolist() == ref.action_mask.tolist()


def _agree(bn, env, n_actions, *, episodes, seed, track):
    """Random rollouts: bn.evaluate (cached) and the same BN uncached agree step by step, latches included."""
    ref_bn = bn.uncached()
    rng = np.random.default_rng(seed)
    t_fast, t_ref = (bn.new_tracker(), ref_bn.new_tracker()) if track else (None, None)
    steps = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + ep)
        if track:
            t_fast.reset()
            t_ref.reset()
        done = False
        while not done:
            _same(bn.evaluate(obs, tracker=t_fast), ref_bn.evaluate(obs, tracker=t_ref))
            if track:
                assert t_fast.latched.tolist() == t_ref.latched.tolist() and t_fast.key == t_ref.key
            obs, _, te, tr, _ = env.step(int(rng.integers(n_actions)))
            done, steps = te or tr, steps + 1
    return steps


def _bits_bn():
    """A BN over BitsEnv(6, 4): chained, latched subgoals and a fire_when, to exercise every part of evaluate."""
    return PreconditionBN(
        n_actions=4,
        states=[State("a", lambda o: o[..., 0:2]), State("b", lambda o: o[..., 2]), State("c", lambda o: o[..., 3:6])],
        predicates=[Predicate("a0", ("a",), lambda a: a[..., 0] == 1), Predicate("ab", ("a", "b"), lambda a, b: a[..., 1] == b),
                    Predicate("c_any", ("c",), lambda c: c.any(axis=-1)), Predicate("always", (), lambda: True)],
        subgoals=[Subgoal("s2", "s1 & c_any"), Subgoal("s1", "a0", latch=True), Subgoal("s3", "s2 | ab", latch=True)],
        structural=[StructuralAction("x", 2, "a0 & ~s2", serves="s2", fire_when="ab"),
                    StructuralAction("y", 3, "c_any & always", serves="s3"), StructuralAction("z", 3, "s1 & ab")],
    )


@pytest.mark.parametrize("track", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cached_evaluation_agrees_with_the_reference_on_toy_bns(seed, track):
    assert _agree(key_door_bn(), KeyDoorLine(), 5, episodes=8, seed=seed, track=track) > 100
    assert _agree(key_door_bn("at_key"), KeyDoorLine(), 5, episodes=4, seed=seed, track=track) > 50
    assert _agree(_bits_bn(), BitsEnv(6, 4), 4, episodes=10, seed=seed, track=track) == 200


@pytest.mark.parametrize("drop_rule", ["ball_route", "local"])
@pytest.mark.parametrize("track", [True, False])
def test_cached_evaluation_agrees_with_the_reference_on_obstructed_maze(drop_rule, track):
    pytest.importorskip("minigrid")
    import gymnasium as gym

    from precondrl.domains.obstructed_maze import ENV_ID, make_bn

    bn = make_bn(drop_rule=drop_rule)
    for seed in (0, 1, 2):
        _agree(bn, gym.make(ENV_ID, max_steps=150), 7, episodes=3, seed=seed, track=track)
    stats = bn.cache.stats()
    assert stats["observation"]["hits"] > stats["observation"]["misses"] > 0  # the memo did serve most steps


def test_cache_false_is_the_reference_and_remembers_nothing():
    bn = key_door_bn()
    off = PreconditionBN(n_actions=5, states=bn.states, predicates=bn.predicates, subgoals=bn.subgoals,
                         structural=bn.structural, navigation=bn.navigation, noop_action=bn.noop_action, cache=False)
    assert off.cache is None and bn.uncached().cache is None and bn.cache is not None
    obs = np.array([2 / 7, 0, 0], dtype=np.float32)
    a, b = off.evaluate(obs), off.evaluate(obs)
    assert a is not b and a.action_mask is not b.action_mask  # evaluated afresh at every call
    _same(a, bn.evaluate(obs))
    _same(a, bn.evaluate_reference(obs))
    assert bn.evaluate(obs) is bn.evaluate(obs)  # the cached path shares one evaluation


def test_evaluation_key_is_the_exact_bit_mask():
    bn, keys = _bits_bn(), {}
    for i in range(64):
        obs = np.array([(i >> j) & 1 for j in range(6)], dtype=np.int8)
        ev = bn.evaluate(obs)
        assert ev.key == sum(1 << j for j, b in enumerate(ev.bits) if b)
        assert keys.setdefault(ev.key, ev.bits) == ev.bits  # one key, one BN state
    assert len(keys) > 4


def test_stats_count_hits_and_misses_per_table():
    bn = key_door_bn()
    assert set(bn.cache.stats()) == set(TABLES)
    obs = np.array([2 / 7, 0, 0], dtype=np.float32)
    tracker = bn.new_tracker()
    assert bn.evaluate(obs, tracker=tracker).action_mask.any()
    s = bn.cache.stats()
    assert s["states"] == {"hits": 0, "misses": 1, "entries": 1} and s["predicate"]["misses"] == 4
    assert s["bits"]["misses"] == 1 and s["mask"]["misses"] == 1 and s["observation"]["entries"] == 0
    bn.evaluate(obs, tracker=tracker)
    assert bn.cache.stats()["states"] == {"hits": 1, "misses": 1, "entries": 1}
    bn.evaluate(np.array([3 / 7, 0, 0], dtype=np.float32))  # a new position, same inventory: "inv" hits
    s = bn.cache.stats()
    assert s["predicate"]["hits"] == 2 and s["predicate"]["misses"] == 6 and s["bits"]["misses"] == 2
    bn.cache.clear()
    assert all(t == {"hits": 0, "misses": 0, "entries": 0} for t in bn.cache.stats().values())
    _same(bn.evaluate(obs), bn.evaluate_reference(obs))  # refills after a clear


def test_one_size_limit_caps_every_table():
    bn = PreconditionBN(n_actions=3, states=[State("x", lambda o: o[..., 0])],
                        predicates=[Predicate("big", ("x",), lambda x: x > 4)],
                        structural=[StructuralAction("act", 2, "big")], memo_key=lambda o: float(o[0]), cache_size=3)
    assert bn.cache.size == 3
    for x in range(10):
        ev = bn.evaluate(np.array([float(x)]))
        assert ev.legal.tolist() == [x > 4]
    s = bn.cache.stats()
    assert s["observation"] == {"hits": 0, "misses": 10, "entries": 3}
    assert s["states"]["entries"] == s["predicate"]["entries"] == 3 and s["bits"]["entries"] == 2
    assert bn.evaluate(np.array([9.0])).legal.tolist() == [True]  # past the limit: evaluated, not remembered


def test_observation_tables_are_per_latch_state():
    bn = PreconditionBN(n_actions=3, states=[State("x", lambda o: o[..., 0])],
                        predicates=[Predicate("p", ("x",), lambda x: x > 0)],
                        subgoals=[Subgoal("done", "p", latch=True)],
                        structural=[StructuralAction("act", 2, "~done")], memo_key=lambda o: o.tobytes())
    tracker = bn.new_tracker()
    zero, one = np.array([0.0]), np.array([1.0])
    assert bn.evaluate(zero, tracker=tracker).legal.tolist() == [True]
    assert bn.evaluate(one, tracker=tracker).legal.tolist() == [False]
    assert bn.evaluate(zero, tracker=tracker).legal.tolist() == [False]  # latched: another table than the first zero
    assert bn.evaluate(zero, tracker=tracker).legal.tolist() == [False]  # a hit in the latched table
    assert bn.evaluate(zero).legal.tolist() == [True]  # no tracker: nothing latches
    assert bn.cache.stats()["observation"] == {"hits": 1, "misses": 4, "entries": 4}


def test_serves_is_public_and_read_only():
    bn = key_door_bn()
    assert bn.serves == (0, 1)
    with pytest.raises(AttributeError):
        bn.serves = (None, None)


@pytest.mark.parametrize("kw, match", [(dict(cache="yes"), "cache must be True or False"),
                                       (dict(cache_size=0), "cache_size must be a positive int"),
                                       (dict(cache_size=2.5), "cache_size must be a positive int")])
def test_bad_cache_arguments_raise(kw, match):
    with pytest.raises(BNValidationError, match=match):
        PreconditionBN(n_actions=2, states=[State("x", lambda o: o)], predicates=[Predicate("p", ("x",), bool)],
                       structural=[StructuralAction("a", 1, "p")], **kw)
    with pytest.raises(ValueError, match="positive int"):
        EvalCache(1, size=0)


def test_uncached_raises_the_same_errors():
    bn = key_door_bn()
    for b in (bn, bn.uncached()):
        with pytest.raises(Exception, match="not finite") as e:
            b.evaluate(np.array([np.nan, 0, 0], dtype=np.float32))
        assert type(e.value).__name__ == "ObservationError"
        with pytest.raises(Exception, match="could not read the observation"):
            b.evaluate("not an array")


@pytest.mark.parametrize("memo_key", [None, lambda o: o.tobytes()])
def test_clearing_mid_episode_changes_no_result(memo_key):
    toy = key_door_bn()
    bn = PreconditionBN(n_actions=5, states=toy.states, predicates=toy.predicates, subgoals=toy.subgoals,
                        structural=toy.structural, navigation=toy.navigation, memo_key=memo_key)
    ref = bn.uncached()
    env, rng = KeyDoorLine(), np.random.default_rng(5)
    t_fast, t_ref = bn.new_tracker(), ref.new_tracker()
    obs, _ = env.reset(seed=0)
    for step in range(120):
        if step % 7 == 3:
            bn.cache.clear()
        _same(bn.evaluate(obs, tracker=t_fast), ref.evaluate(obs, tracker=t_ref))
        assert t_fast.latched.tolist() == t_ref.latched.tolist()
        obs, _, te, tr, _ = env.step(int(rng.integers(5)))
        if te or tr:
            obs, _ = env.reset(seed=step)
            t_fast.reset()
            t_ref.reset()


def test_state_values_with_equal_bytes_but_another_dtype_or_shape_are_not_a_memo_hit():
    """The memo keys a state on its dtype and shape as well as its bytes (a regression: 0j hit 0.0's entry)."""
    bn = PreconditionBN(
        n_actions=2, states=[State("x", lambda o: o)],
        predicates=[Predicate("one", ("x",), lambda x: np.asarray(x).reshape(-1)[0] == 1),
                    Predicate("flat", ("x",), lambda x: np.ndim(x) == 1)],
        subgoals=[Subgoal("g", "one & flat")], structural=[StructuralAction("act", 1, "one & flat", serves="g")])
    ref = bn.uncached()
    bn.evaluate(np.zeros(3))
    with pytest.raises(ObservationLayoutError, match="complex"):  # 0j has 0.0's bytes: it must not hit its entry
        bn.evaluate(np.zeros(3, np.complex64))
    one = np.array([1, 0], dtype=np.int64)
    bn.evaluate(one)
    for other in (one.view(np.float64), one.reshape(1, 2)):  # int64 1 has float64 5e-324's bytes; (2,) has (1, 2)'s
        _same(bn.evaluate(other), ref.evaluate(other))
    assert not bn.evaluate(one.view(np.float64)).predicates[0] and not bn.evaluate(one.reshape(1, 2)).predicates[1]
