"""The wrappers' transition memo changes nothing: memoize=True on a cached BN == memoize=False on the reference."""

import gymnasium as gym
import numpy as np
import pytest
from toys import KeyDoorLine, key_door_bn

from precondrl import Enforcer, MemoryTracer, Observer, PreconditionBN, Verifier
from precondrl.placements.transitions import Node, TransitionMemo


def _keyed_key_door_bn():
    """The key-door BN with a memo key (the whole observation), so its wrappers memoise transitions."""
    bn = key_door_bn()
    return PreconditionBN(n_actions=bn.n_actions, states=bn.states, predicates=bn.predicates, subgoals=bn.subgoals,
                          structural=bn.structural, navigation=bn.navigation, noop_action=bn.noop_action,
                          memo_key=lambda o: o.tobytes())


WRAPPERS = {
    "observe": lambda env, bn, **kw: Observer(env, bn, **kw),
    "sv": lambda env, bn, **kw: Verifier(env, bn, **kw),
    "sv_random": lambda env, bn, **kw: Verifier(env, bn, fallback="random", seed=3, **kw),
    "se": lambda env, bn, **kw: Enforcer(env, bn, **kw),
}


def _plain(obs):
    """An observation as lists (comparable with ==): MiniGrid's image, or the array."""
    return (obs["image"] if isinstance(obs, dict) else obs).tolist()


def _rollout(env, n_actions, *, episodes, seed):
    """(obs, reward, done flags, info, BN state) of every step of seeded random episodes."""
    rng, out = np.random.default_rng(seed), []
    for ep in range(episodes):
        obs, info = env.reset(seed=seed * 100 + ep)
        out.append((_plain(obs), info["action_mask"].tolist(), info["precond"]))
        done = False
        while not done:
            obs, r, te, tr, info = env.step(int(rng.integers(n_actions)))
            out.append((_plain(obs), r, te, tr, info["action_mask"].tolist(), info["precond"], env.evaluation.key))
            done = te or tr
    return out


def _compare(make_env, bn, placement, *, episodes, seed):
    """A memoised wrapper over the cached BN and an unmemoised one over the reference give identical steps."""
    fast_trace, ref_trace = MemoryTracer(), MemoryTracer()
    fast = WRAPPERS[placement](make_env(), bn, tracer=fast_trace)
    ref = WRAPPERS[placement](make_env(), bn.uncached(), tracer=ref_trace, memoize=False)
    n = int(fast.action_space.n)
    a, b = _rollout(fast, n, episodes=episodes, seed=seed), _rollout(ref, n, episodes=episodes, seed=seed)
    assert len(a) == len(b) and a == b
    assert fast_trace.events == ref_trace.events
    assert ref.memo.n_transitions == 0 and len(ref.memo) == 0
    return fast, len(a)


@pytest.mark.parametrize("placement", sorted(WRAPPERS))
@pytest.mark.parametrize("seed", [0, 1])
def test_memoised_wrappers_agree_with_the_reference_on_a_toy(placement, seed):
    fast, steps = _compare(KeyDoorLine, _keyed_key_door_bn(), placement, episodes=6, seed=seed)
    assert 0 < fast.memo.n_transitions < steps  # transitions were remembered, and reused
    _compare(KeyDoorLine, key_door_bn(), placement, episodes=3, seed=seed)  # no memo key: nodes only


@pytest.mark.parametrize("placement", ["observe", "sv", "se"])
def test_memoised_wrappers_agree_with_the_reference_on_obstructed_maze(placement):
    pytest.importorskip("minigrid")
    from precondrl.domains.obstructed_maze import ENV_ID, make_bn

    fast, steps = _compare(lambda: gym.make(ENV_ID, max_steps=120), make_bn(), placement, episodes=3, seed=5)
    assert 0 < fast.memo.n_transitions < steps


def test_memoize_false_remembers_nothing_and_is_recorded():
    env = Enforcer(KeyDoorLine(), _keyed_key_door_bn(), memoize=False)
    env.reset(seed=0)
    first = env._node
    for _ in range(20):
        env.step(1)
    assert env.memo.n_transitions == 0 and len(env.memo) == 0 and not first.next
    on = Enforcer(KeyDoorLine(), _keyed_key_door_bn())
    on.reset(seed=0)
    for _ in range(20):
        on.step(1)
    assert on.memo.n_transitions > 0 and len(on.memo) > 0


def test_transition_memo_caps():
    bn = _keyed_key_door_bn()
    memo = TransitionMemo(bn, max_nodes=1, max_transitions=1)
    obs = [np.array([p / 7, 0, 0], dtype=np.float32) for p in (0, 2, 5)]
    evs = [bn.evaluate(o) for o in obs]
    nodes = [memo.node_of(ev, "se", np.zeros(2, bool), b"\0\0") for ev in evs]
    assert len(memo) == 1 and isinstance(nodes[0], Node) and nodes[0].info["placement"] == "se"
    assert memo.node_of(evs[0], "se", np.zeros(2, bool), b"\0\0") is nodes[0]
    memo.link(nodes[0], b"a", nodes[1])
    memo.link(nodes[0], b"b", nodes[2])
    memo.link(nodes[0], None, nodes[2])
    assert memo.n_transitions == 1 and nodes[0].next == {b"a": nodes[1]}
    assert memo.key is bn.memo_key and TransitionMemo(bn, enabled=False).key(obs[0]) is None
