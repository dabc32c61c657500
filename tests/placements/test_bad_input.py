"""Bad actions into every wrapper's ``step`` raise InvalidActionError naming the value (never another error).

Discrete wrappers (Observer, Verifier, Enforcer) on the toy corridor and the real ObstructedMaze, and
the compound Fetch wrappers (CompoundObserver, CompoundVerifier, CompoundEnforcer, SubgoalTargets).
Valid actions are stepped first so that the wrappers' decision memos are warm: a bad action must be
refused on the memo path too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from toys import KeyDoorLine, key_door_bn

from precondrl import Enforcer, Observer, Verifier
from precondrl.core.errors import InvalidActionError, check_discrete_action

FUZZ = settings(deadline=None, database=None, suppress_health_check=list(HealthCheck))


class _Opaque:
    def __repr__(self) -> str:
        return "<opaque action>"


class _BrokenInt:
    def __int__(self) -> int:
        raise RuntimeError("no int for you")

    def __repr__(self) -> str:
        return "<broken int>"


def bad_discrete(n: int) -> list[Any]:
    """Actions no Discrete(n) wrapper may execute (none is hash-equal to a valid id)."""
    return [float("nan"), float("inf"), -float("inf"), np.float32("nan"), np.float64("inf"), np.array(np.nan),
            np.array(np.inf), 1.5, np.float32(0.5), np.array(1.5), "1", "left", b"1", None, _Opaque(), _BrokenInt(),
            [1], (1,), np.array([1]), np.array([[1]]), np.array([1, 0]), np.zeros(0, np.int64), {}, {1: 2}, 1 + 2j,
            10**30, -(10**30), -1, n, n + 7, np.int64(-1), np.int64(n), np.uint64(2**64 - 1), np.array("1"),
            np.array(["1"]), np.array([np.nan])]


def _discrete_envs() -> Iterator[tuple[str, Callable[[], gym.Env[Any, Any]]]]:
    yield "observer-toy", lambda: Observer(KeyDoorLine(), key_door_bn())
    yield "verifier-toy", lambda: Verifier(KeyDoorLine(), key_door_bn())
    yield "enforcer-toy", lambda: Enforcer(KeyDoorLine(), key_door_bn())
    from precondrl.domains.obstructed_maze import make_env

    for placement in ("baseline", "sv", "se"):
        yield f"om-{placement}", lambda p=placement: make_env(p)  # type: ignore[misc]


DISCRETE = list(_discrete_envs())


def _warm(env: gym.Env[Any, Any], steps: int = 30) -> int:
    """Reset and step every valid action a few times (fills the decision memos); return n."""
    n = int(env.action_space.n)  # type: ignore[attr-defined]
    env.reset(seed=0)
    for t in range(steps):
        _, _, term, trunc, _ = env.step(t % n)
        if term or trunc:
            env.reset()
    return n


@pytest.mark.parametrize("name, make", DISCRETE, ids=[d[0] for d in DISCRETE])
def test_bad_discrete_actions_raise_invalid_action_error_naming_the_value(name: str, make: Any) -> None:
    env = make()
    n = _warm(env)
    for action in bad_discrete(n):
        with pytest.raises(InvalidActionError) as e:
            env.step(action)
        assert repr(action)[:40] in str(e.value) or "<" in repr(action), (action, str(e.value))
    for ok in (0, np.int64(1), np.array(0), 1.0, np.float32(0.0), True, np.True_):  # whole numbers in range: ids
        _, _, term, trunc, _ = env.step(ok)
        if term or trunc:
            env.reset()


def _oracle(action: Any, n: int) -> bool:
    """Whether ``action`` is a valid id of Discrete(n): a real scalar that is a whole number in range."""
    if isinstance(action, str | bytes) or np.ndim(action) != 0:
        return False
    v = action.item() if isinstance(action, np.ndarray | np.generic) else action
    if isinstance(v, bytes | str | complex) or v is None:
        return False
    return isinstance(v, int | float) and math.isfinite(v) and v == int(v) and 0 <= v < n


ACTIONS = st.one_of(
    st.integers(-5, 12), st.integers(), st.floats(), st.floats(-1, 8).map(round).map(float), st.booleans(),
    hnp.arrays(st.sampled_from([np.int64, np.uint8, np.float32, np.float64, np.complex64]),
               hnp.array_shapes(min_dims=0, max_dims=2, min_side=0, max_side=3), elements=st.integers(0, 8)),
    hnp.arrays(np.bool_, hnp.array_shapes(min_dims=0, max_dims=2, min_side=0, max_side=3)),
    hnp.from_dtype(np.dtype(np.float64)), hnp.from_dtype(np.dtype(np.int64)),
    st.text(max_size=3), st.none(), st.lists(st.integers(0, 3), max_size=3), st.complex_numbers(),
)


@pytest.mark.expensive
def test_fuzzed_discrete_actions_step_or_raise_invalid_action_error() -> None:
    seen = {"n": 0, "valid": 0}
    t0 = time.process_time()
    envs = [make() for _, make in DISCRETE]
    sizes = [_warm(env) for env in envs]

    @settings(FUZZ, max_examples=1200)
    @given(ACTIONS, st.integers(0, len(envs) - 1))
    def check(action: Any, which: int) -> None:
        env, n = envs[which], sizes[which]
        seen["n"] += 1
        valid = _oracle(action, n)
        # the decision memo is looked up by integer actions only: a complex 1 + 0j (== 1) is refused too
        try:
            _, _, term, trunc, _ = env.step(action)
        except InvalidActionError:
            assert not valid, f"{action!r} is a valid action id of Discrete({n})"
            return
        assert valid, f"{action!r} was executed by a Discrete({n}) wrapper"
        seen["valid"] += 1
        if term or trunc:
            env.reset()

    check()
    print(f"\n[fuzz] discrete wrapper actions: {seen['n']} generated cases tried, {seen['valid']} valid; "
          f"{time.process_time() - t0:.1f} s CPU")
    assert seen["n"] >= 1200


def test_check_discrete_action_accepts_ids_and_names_every_bad_value() -> None:
    assert [check_discrete_action(a, 5) for a in (3, np.int8(3), np.array(3), 3.0, np.float32(3), True)] == [3] * 5 + [1]
    for action in bad_discrete(5):
        with pytest.raises(InvalidActionError, match="0..4"):
            check_discrete_action(action, 5)
    with pytest.raises(InvalidActionError, match=r"array\(\[1, 0\]\) \(shape \(2,\), dtype int64\)"):
        check_discrete_action(np.array([1, 0]), 5)
    with pytest.raises(InvalidActionError, match="SE navigation index inf is not an integer action id in 0..2 .hint"):
        check_discrete_action(float("inf"), 3, "SE navigation index", " (hint)")


# ------------------------------------------------------------------------------------------ Fetch
@pytest.fixture(scope="module")
def fetch_envs() -> dict[str, gym.Env[Any, Any]]:
    pytest.importorskip("gymnasium_robotics")
    from precondrl.domains.fetch import make_env

    envs = {p: make_env(p) for p in ("baseline", "sv", "se", "se_targets")}  # slow to build: once per module
    for env in envs.values():
        env.reset(seed=0)
    return envs


def bad_compound(dim: int) -> list[tuple[Any, str]]:
    """(action, what the message must say) for a wrapper whose policy action has ``dim`` entries."""
    z = [0.0] * dim
    return [
        (np.full(dim, np.nan), "not finite"), (np.array([np.inf] + z[1:]), "not finite"),
        ([0.0] * (dim - 1) + [-np.inf], "not finite"), ([1e300] + z[1:], "not finite"),  # inf in float32
        (np.zeros(dim + 1), f"expected \\({dim},\\)"), (np.zeros(dim - 1), f"expected \\({dim},\\)"),
        (np.zeros((1, dim)), f"shape \\(1, {dim}\\)"), (0.5, "shape \\(\\)"), ([], "shape \\(0,\\)"),
        (np.zeros(dim, bool), "not an array of real numbers"), (np.zeros(dim, complex), "not an array of real"),
        (np.array(["0"] * dim), "not an array of real"), ("0" * dim, "not an array of real"),
        (None, "None is not an array"), (_Opaque(), "<opaque action>"), ({}, "not an array of real"),
        ([0.0] * (dim - 1) + [None], "not an array of real"), ([[0.0], [0.0, 0.0]], "not an array of real"),
    ]


OVERFLOW = pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")  # 1e300 -> float32


@OVERFLOW
@pytest.mark.parametrize("placement", ["baseline", "sv", "se", "se_targets"])
def test_bad_compound_actions_raise_invalid_action_error_naming_the_value(
        fetch_envs: dict[str, gym.Env[Any, Any]], placement: str) -> None:
    env = fetch_envs[placement]
    dim = int(env.action_space.shape[0])  # type: ignore[index]
    for action, says in bad_compound(dim):
        with pytest.raises(InvalidActionError, match=says):
            env.step(action)
    for ok in (np.zeros(dim, np.float32), [0.0] * dim, np.zeros(dim, np.int64), np.ones(dim, np.float64)):
        _, _, term, trunc, _ = env.step(ok)
        if term or trunc:
            env.reset()


@pytest.mark.expensive
@OVERFLOW
def test_fuzzed_compound_actions_step_or_raise_invalid_action_error(
        fetch_envs: dict[str, gym.Env[Any, Any]]) -> None:
    seen = {"n": 0, "valid": 0}
    t0 = time.process_time()
    names = sorted(fetch_envs)
    actions = st.one_of(
        hnp.arrays(st.sampled_from([np.float32, np.float64, np.float16]),
                   hnp.array_shapes(min_dims=0, max_dims=2, min_side=0, max_side=5),
                   elements=st.floats(-2, 2, width=16) | st.sampled_from([np.nan, np.inf, -np.inf])),
        hnp.arrays(st.sampled_from([np.int64, np.bool_]), st.sampled_from([(3,), (4,), (2, 2)])),
        st.lists(st.floats(width=32) | st.none() | st.text(max_size=1), min_size=2, max_size=5),
        st.floats() | st.none() | st.text(max_size=4),
    )

    @settings(FUZZ, max_examples=200)
    @given(actions, st.sampled_from(names))
    def check(action: Any, placement: str) -> None:
        env = fetch_envs[placement]
        dim = int(env.action_space.shape[0])  # type: ignore[index]
        seen["n"] += 1
        try:
            arr = np.asarray(action)
            valid = arr.dtype.kind in "fiu" and arr.shape == (dim,) and bool(np.isfinite(arr.astype(np.float32)).all())
        except (ValueError, TypeError):
            valid = False
        try:
            _, _, term, trunc, _ = env.step(action)
        except InvalidActionError:
            assert not valid, f"{action!r} is a valid action for {placement}"
            return
        assert valid, f"{action!r} was executed by {placement}"
        seen["valid"] += 1
        if term or trunc:
            env.reset()

    check()
    print(f"\n[fuzz] compound wrapper actions: {seen['n']} generated cases tried, {seen['valid']} valid; "
          f"{time.process_time() - t0:.1f} s CPU")
    assert seen["n"] >= 200
