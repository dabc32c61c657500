"""The goal HER replay: ``future`` relabelling within the goal pool, the ring, reach flags and sweeps."""

from __future__ import annotations

import numpy as np

from precondrl.agents.goal_replay import HERReplay


def test_her_future_relabelling_is_correct():
    n = 10
    pool = np.ones(n, dtype=bool)
    pool[[7]] = False  # a "held-out" node: never a relabelled goal
    r = HERReplay(100, n, goal_pool=pool)
    # episode A: 0 -> 1 -> 2 -> 7 -> 3 (goal 9 never reached); episode B: 4 -> 5 -> 6 (goal 6)
    r.add_episode([0, 1, 2, 7], [0, 0, 0, 0], [1, 2, 7, 3], [9, 9, 9, 9])
    r.add_episode([4, 5], [1, 1], [5, 6], [6, 6])
    rng = np.random.default_rng(0)
    achieved_a = {0: [1, 2, 3], 1: [2, 3], 2: [3], 7: [3]}  # node -> future achieved goals in the pool
    for _ in range(50):
        b = r.sample(rng, 4, her_ratio=1.0, uniform_per_goal=0)
        assert b.n_relabelled == 4
        for g, nodes, nxt in zip(b.goals, b.node, b.nxt, strict=True):
            assert pool[g]
            start = int(nodes[0])
            if start in achieved_a:
                assert g in achieved_a[start]
            else:
                assert start in (4, 5) and g in (5, 6)
            # the HER segment is contiguous and ends exactly where the goal is achieved
            assert nxt[-1] == g
            assert (nodes[1:] == nxt[:-1]).all()
    b = r.sample(rng, 8, her_ratio=0.0, uniform_per_goal=3)
    assert b.n_relabelled == 0 and set(b.goals) <= {9, 6}
    assert all(len(x) >= 3 for x in b.node)


def test_replay_ring_overwrites_oldest():
    r = HERReplay(5, 10)
    r.add_episode([0, 1, 2], [0, 0, 0], [1, 2, 3], [3, 3, 3])
    r.add_episode([4, 5, 6], [0, 0, 0], [5, 6, 7], [7, 7, 7])
    assert len(r) == 5 and r.total == 6
    b = r.sample(np.random.default_rng(1), 20, her_ratio=1.0, uniform_per_goal=0)
    for nodes in b.node:
        assert 0 not in nodes  # the oldest transition is gone


def test_replay_reach_flags_segments_that_end_on_their_goal_and_sweep_returns_every_move():
    r = HERReplay(100, 10, 3)
    r.add_episode([0, 1, 2], [0, 2, 1], [1, 2, 3], [9, 9, 9])  # goal 9 never reached
    r.add_episode([4, 5], [1, 1], [5, 6], [6, 6])  # reached
    rng = np.random.default_rng(0)
    for _ in range(30):
        b = r.sample(rng, 4, her_ratio=1.0, uniform_per_goal=0, sweep=True)
        for g, nodes, nxt, reach in zip(b.goals, b.node, b.nxt, b.reach, strict=True):
            assert reach > 0 and nxt[reach - 1] == g  # relabelled: the stretch ends on its goal
            swept = set(zip(nodes[reach:].tolist(), nxt[reach:].tolist(), strict=True))
            assert swept == {(0, 1), (1, 2), (2, 3), (4, 5), (5, 6)}
    b = r.sample(rng, 20, her_ratio=0.0, uniform_per_goal=1)
    for g, reach in zip(b.goals, b.reach, strict=True):
        assert (reach > 0) == (g == 6)  # only the episode that reached its goal is a return bound
    r.add_episode([0], [4], [7], [9])  # a slot past the declared width grows the move table
    assert (0, 4, 7) in set(zip(*(a.tolist() for a in r.moves()), strict=True))
