import copy

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("minigrid")
from minigrid.core.world_object import Ball, Box, Door, Key
from toys import assert_replay_legal, random_episodes

from precondrl import Enforcer, MemoryTracer, Observer, Verifier
from precondrl.domains.obstructed_maze import ENV_ID, _patch_key, _route_key, ball_route, make_bn, make_env


class Recorder(gym.Wrapper):
    """Sits under a placement and logs (obs the action was chosen on, action the env ran)."""

    def __init__(self, env):
        super().__init__(env)
        self.log, self.starts = [], []

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self.obs = obs
        self.starts.append(len(self.log))
        return obs, info

    def step(self, a):
        self.log.append((self.obs, int(a)))
        out = self.env.step(a)
        self.obs = out[0]
        return out


def _raw(max_steps=576):
    return gym.make(ENV_ID, max_steps=max_steps)


def test_bn_matches_the_paper_table():
    bn = make_bn()
    assert bn.navigation == (0, 1, 2) and len(bn.structural) == 5 and bn.n_predicates == 10  # Table 2's 9 + ball_beside
    assert make_bn(drop_rule="local", drop_autofire="legal").n_predicates == 9
    assert {sa.name for sa in bn.structural} == {"toggle_box", "pickup_key", "toggle_door", "drop_key", "pickup_ball"}
    assert bn.inert == (6,) and bn.noop_action == 6


def test_predicates_agree_with_the_real_env_state():
    bn = make_bn()
    env = Observer(_raw(), bn)
    rng = np.random.default_rng(0)
    seen = set()
    for ep in range(6):
        env.reset(seed=ep)
        for _ in range(300):
            u = env.unwrapped
            front, carried = u.grid.get(*u.front_pos), u.carrying
            v = env.evaluation.values()
            assert v["front_is_box"] == isinstance(front, Box)
            assert v["front_is_key"] == isinstance(front, Key)
            assert v["front_is_locked_door"] == (isinstance(front, Door) and front.is_locked)
            assert v["front_is_open_door"] == (isinstance(front, Door) and front.is_open)
            assert v["front_is_ball"] == (isinstance(front, Ball) and front.color == "blue")
            assert v["carrying_key"] == isinstance(carried, Key)
            assert v["hands_empty"] == (carried is None)
            if v["front_droppable"]:
                assert front is None
            seen |= {k for k, x in v.items() if x}
            _, _, te, tr, _ = env.step(int(rng.integers(7)))
            if te or tr:
                break
    assert {"front_is_box", "front_is_key", "carrying_key", "front_droppable"} <= seen


def _effect(name, before, after, reward):
    bf, af = before.grid.get(*before.front_pos), after.grid.get(*after.front_pos)
    if name == "toggle_box":
        return isinstance(bf, Box) and isinstance(af, Key)
    if name == "pickup_key":
        return isinstance(after.carrying, Key) and before.carrying is None
    if name == "toggle_door":
        return isinstance(af, Door) and af.is_open and not bf.is_open
    if name == "drop_key":
        return after.carrying is None and isinstance(af, Key)
    if name == "pickup_ball":
        return reward > 0
    raise AssertionError(name)


@pytest.mark.parametrize("drop_rule", ["ball_route", "local"])
def test_memo_key_agrees_with_reading_every_state(drop_rule):
    """The BN's memo and the wrapper's memoised transitions agree with evaluating every state, latches included."""
    fast, full = make_bn(drop_rule=drop_rule), make_bn(drop_rule=drop_rule)
    full = full.uncached()  # the same BN evaluated by the reference, from its states, at every step
    env = Observer(_raw(), fast)
    tracker = full.new_tracker()
    rng = np.random.default_rng(3)
    steps = 0
    for ep in range(10):
        obs, _ = env.reset(seed=500 + ep)
        tracker.reset()
        for _ in range(200):
            ref = full.evaluate(obs, tracker=tracker)
            ev = env.evaluation
            assert (ev.predicates == ref.predicates).all() and (ev.subgoals == ref.subgoals).all()
            assert (ev.legal == ref.legal).all() and ev.active_subgoal == ref.active_subgoal
            obs, _, te, tr, _ = env.step(int(rng.integers(7)))
            steps += 1
            if te or tr:
                break
    assert env.memo.n_transitions < steps / 2  # most steps were memoised transitions


def test_memo_keys_are_the_local_bytes_or_the_whole_view():
    """The byte-range keys equal the array slices they stand for, on real views."""
    env = Enforcer(_raw(), make_bn())
    rng, whole = np.random.default_rng(4), 0
    for ep in range(5):
        obs, _ = env.reset(seed=700 + ep)
        for _ in range(300):
            img = obs["image"]
            # patch types column by column, each followed by the colours (and state) a state reads of that cell
            t, c = img[..., 0].tolist(), img[..., 1].tolist()
            local = (t[2][4], t[2][5], t[2][6], c[2][6], t[3][4], t[3][5], c[3][5], int(img[3, 5, 2]), t[3][6],
                     t[4][4], t[4][5], t[4][6], c[4][6])
            assert _patch_key(obs) == local
            key = _route_key(obs)
            whole += key == img.tobytes()
            assert key in (img.tobytes(), local)
            assert _patch_key({"image": np.asfortranarray(img)}) == local  # not C-contiguous: read from a copy
            obs, _, te, tr, _ = env.step(int(rng.integers(3)))
            if te or tr:
                break
    assert whole > 0  # the whole view was the key somewhere (a key carried with the ball in view)


@pytest.mark.expensive
def test_rules_are_sound_against_the_real_env():
    """rule true => the action has its modelled effect; rule false => a no-op or out of the task order.

    The one deliberate exception: ``drop_key`` refuses cells where a dropped key could block a
    passage (``front_droppable``), e.g. in front of a doorway.
    """
    bn = make_bn()
    env = Enforcer(_raw(), bn)  # random navigation + SE, so that every stage is visited often
    rng = np.random.default_rng(1)
    legal_checked = dict.fromkeys((sa.name for sa in bn.structural), 0)
    steps = 0
    for ep in range(40):
        env.reset(seed=100 + ep)
        done = False
        while not done and steps < 5000:
            ev = env.evaluation
            u = env.unwrapped
            for i, sa in enumerate(bn.structural):
                if not ev.legal[i] and steps % 4:  # illegal cases: every 4th step keeps the test fast
                    continue
                clone = copy.deepcopy(u)
                _, r, _, _, _ = clone.step(sa.action)
                ok = _effect(sa.name, u, clone, r)
                if ev.legal[i]:
                    assert ok, f"{sa.name} legal but had no effect (seed {100 + ep})"
                    legal_checked[sa.name] += 1
                elif ok:  # allowed only out of stage order, or a drop refused by the no-blocking margin
                    margin = sa.name == "drop_key" and not ev.values()["front_droppable"]
                    assert margin or bn.subgoal_names[ev.active_subgoal] != sa.serves, f"{sa.name}: missed firing"
            _, _, te, tr, _ = env.step(int(rng.integers(3)))
            done, steps = te or tr, steps + 1
    assert min(legal_checked.values()) > 0, legal_checked


def _reachable(u, blocked=None):
    """Cells the agent can reach (doors and the ball count as passable), by BFS on the real grid."""
    start = tuple(int(v) for v in u.agent_pos)
    seen, todo = {start}, [start]
    while todo:
        x, y = todo.pop()
        for nx, ny in ((x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)):
            cell = u.grid.get(nx, ny)
            ok = cell is None or isinstance(cell, (Door, Ball))
            if ok and (nx, ny) != blocked and (nx, ny) not in seen and 0 <= nx < u.width and 0 <= ny < u.height:
                seen.add((nx, ny))
                todo.append((nx, ny))
    return seen


def _ball_cell(u):
    return next((x, y) for x in range(u.width) for y in range(u.height)
                if isinstance(u.grid.get(x, y), Ball) and u.grid.get(x, y).color == "blue")


@pytest.mark.expensive
def test_a_droppable_cell_never_cuts_the_agent_off_the_ball():
    """Wherever ``front_droppable`` holds, a key on the front cell leaves the ball reachable (when it
    was); off a ``ball_route`` (a simple cell) it leaves every other cell reachable too."""
    bn = make_bn()
    env = Enforcer(_raw(), bn)
    rng = np.random.default_rng(2)
    simple = routed = refused = 0
    for ep in range(30):
        obs, _ = env.reset(seed=300 + ep)
        for _ in range(300):
            u = env.unwrapped
            front = tuple(int(v) for v in u.front_pos)
            if u.grid.get(*front) is None:
                if env.evaluation.values()["front_droppable"]:
                    before, after = _reachable(u), _reachable(u, blocked=front)
                    cut = _ball_cell(u) in before and _ball_cell(u) not in after
                    assert not cut, f"seed {300 + ep}: the drop cuts the agent off the ball"
                    if ball_route(obs["image"]):
                        routed += 1
                    else:
                        assert after == before - {front}, f"seed {300 + ep}"
                        simple += 1
                else:
                    refused += 1
            obs, _, te, tr, _ = env.step(int(rng.integers(3)))
            if te or tr:
                break
    assert simple > 100 and routed > 10 and refused > 100, (simple, routed, refused)


def test_ball_route_of_one_view_and_of_a_batch_agree():
    env = Enforcer(_raw(), make_bn())
    rng = np.random.default_rng(4)
    views = []
    for ep in range(20):
        obs, _ = env.reset(seed=700 + ep)
        for _ in range(200):
            views.append(obs["image"])
            obs, _, te, tr, _ = env.step(int(rng.integers(3)))
            if te or tr:
                break
    batch = ball_route(np.stack(views))
    single = [bool(ball_route(v)) for v in views]
    assert batch.tolist() == single and 5 < sum(single) < len(views)


def test_local_drop_rule_never_disconnects_the_grid():
    """``drop_rule="local"`` (the BN before commit 1e5bccf): a droppable cell disconnects nothing at all."""
    bn = make_bn(drop_rule="local")
    env = Enforcer(_raw(), bn)
    rng = np.random.default_rng(2)
    checked = 0
    for ep in range(10):
        env.reset(seed=300 + ep)
        for _ in range(300):
            u = env.unwrapped
            front = tuple(int(v) for v in u.front_pos)
            if u.grid.get(*front) is None and env.evaluation.values()["front_droppable"]:
                assert _reachable(u, blocked=front) == _reachable(u) - {front}, f"seed {300 + ep}"
                checked += 1
            _, _, te, tr, _ = env.step(int(rng.integers(3)))
            if te or tr:
                break
    assert checked > 50
    with pytest.raises(ValueError, match="drop_rule"):
        make_bn(drop_rule="anywhere")


def test_drop_is_refused_in_and_in_front_of_a_doorway():
    bn = make_bn()
    img = np.zeros((7, 7, 3), dtype=np.uint8)
    img[..., 0] = 1  # empty floor everywhere
    img[3, 6, 0] = 5  # the agent carries the key
    assert bn.evaluate({"image": img}).values()["front_droppable"]
    doorway = img.copy()
    doorway[2, 6, 0] = doorway[4, 6, 0] = 2  # walls on both sides of the agent: it stands in a doorway
    assert not bn.evaluate({"image": doorway}).values()["front_droppable"]
    before_door = img.copy()
    before_door[2:5, 4, 0] = 2
    before_door[3, 4, 0] = 4  # a door beyond the front cell, in a wall
    assert not bn.evaluate({"image": before_door}).values()["front_droppable"]
    by_wall = img.copy()
    by_wall[4, 4:7, 0] = 2  # a wall along the right: harmless
    assert bn.evaluate({"image": by_wall}).values()["front_droppable"]


def test_drop_behind_a_doorway_is_allowed_once_the_ball_is_in_reach():
    """The converged baseline's drop: in the ball's room, facing back at the doorway it came through."""
    bn, local = make_bn(), make_bn(drop_rule="local")
    img = np.zeros((7, 7, 3), dtype=np.uint8)
    img[..., 0] = 1
    img[3, 6, 0] = 5  # carrying the key
    img[:, 4, 0] = 2  # the wall beyond the front cell ...
    img[3, 4, 0], img[3, 4, 2] = 4, 0  # ... with the open door right beyond it
    no_ball = bn.evaluate({"image": img}).values()["front_droppable"]
    assert not no_ball and not local.evaluate({"image": img}).values()["front_droppable"]
    img[5, 6, 0], img[5, 6, 1] = 6, 2  # the blue ball two cells to the agent's right
    assert bn.evaluate({"image": img}).values()["front_droppable"]
    assert not local.evaluate({"image": img}).values()["front_droppable"]
    walled = img.copy()
    walled[4, 5:7, 0] = 2  # a wall between the agent and the ball: no route avoids the front cell
    assert not bn.evaluate({"image": walled}).values()["front_droppable"]
    unseen = img.copy()
    unseen[4, 6, 0] = 0  # the cell between them unseen: a route must be seen
    assert not bn.evaluate({"image": unseen}).values()["front_droppable"]
    batch = np.stack([img, walled, unseen, img])
    assert ball_route(batch).tolist() == [True, False, False, True]
    assert bn.evaluate_batch({"image": batch}).predicates[:, bn.predicate_names.index("front_droppable")].tolist() == [
        True, False, False, True]


def _stages(env, n_actions, episodes=60):
    total = 0
    for ep in range(episodes):  # one episode at a time, to read each one's completed stages
        random_episodes(env, n_actions, 1, seed=ep, first_seed=ep)
        total += int(env.get_wrapper_attr("evaluation").subgoals.sum())
    return total / episodes


@pytest.mark.expensive
def test_se_random_policy_completes_more_stages_than_raw_random():
    se = _stages(Enforcer(_raw(), make_bn()), 3)
    raw = _stages(Observer(_raw(), make_bn()), 7)
    assert se > raw + 1.5, (se, raw)


@pytest.mark.parametrize("placement", ["sv", "se"])
def test_no_illegal_structural_action_on_real_rollouts(placement):
    bn = make_bn()
    rec = Recorder(_raw())
    tr = MemoryTracer()
    env = Verifier(rec, bn, tracer=tr) if placement == "sv" else Enforcer(rec, bn, tracer=tr)
    rng = np.random.default_rng(2)
    for ep in range(15):
        env.reset(seed=ep)
        done = False
        while not done:
            _, _, te, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
            done = te or trunc
    structural = assert_replay_legal(bn, rec.log, set(rec.starts))
    assert structural > 0 and tr.counts()["illegal"] == 0
    if placement == "sv":
        assert tr.counts()["blocked"] > 0


def test_max_steps_is_config_and_flat_observation():
    env = make_env("se")
    assert env.unwrapped.max_steps == 576
    assert make_env("raw", max_steps=288).unwrapped.max_steps == 288
    obs, _ = env.reset(seed=0)
    bn = make_bn()
    assert obs.shape == (7 * 7 * 20 + 4 + bn.n_subgoals + 1,) and obs.dtype == np.float32
    assert obs[:980].reshape(49, 20)[:, :11].sum(1).tolist() == [1.0] * 49  # one type per cell
    assert obs[-(bn.n_subgoals + 1):].sum() == 1.0  # g* one-hot
    assert make_env("sl").observation_space.shape == (984 + bn.feature_dim + bn.n_subgoals + 1,)


def test_bn_flip_p_puts_a_noisy_bn_over_an_observer_of_the_true_bn():
    from precondrl import MemoryTracer
    from precondrl.experiments.registry import get_domain

    dom = get_domain("minigrid-om-1dlh")
    own, truth = MemoryTracer(), MemoryTracer()
    env = dom.make_env("sv", tracer=own, truth_tracer=truth, **dom.env_kwargs({"bn_flip_p": 0.1}))
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(1500):
        _, _, term, trunc, _ = env.step(int(rng.integers(7)))
        if term or trunc:
            env.reset()
    assert env.get_wrapper_attr("bn").flip_p == 0.1
    assert own.counts()["illegal"] == 0 < truth.counts()["illegal"]  # SV keeps to its BN; the true BN disagrees
    with pytest.raises(ValueError, match="bn_flip_p"):
        dom.env_kwargs({"flip": 0.1})
