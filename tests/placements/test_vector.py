"""Placement wrappers inside Gymnasium's SyncVectorEnv and AsyncVectorEnv."""

import gymnasium as gym
import numpy as np
import pytest
from toys import KeyDoorLine, key_door_bn

from precondrl import BNValidationError, Enforcer, Verifier
from precondrl.domains import obstructed_maze as om
from precondrl.placements.vector import MaskedVectorEnv

VECTORS = [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv]


def _rollout(vec, n_actions, steps, seed=0):
    rng = np.random.default_rng(seed)
    obs, info = vec.reset(seed=seed)
    events, episodes, masks = [], 0, [info["action_mask"].copy()]
    for _ in range(steps):
        assert np.array_equal(vec.action_masks(), masks[-1])  # what the sub-envs report now
        obs, _, term, trunc, info = vec.step(rng.integers(n_actions, size=vec.num_envs))
        masks.append(info["action_mask"].copy())
        for i in np.flatnonzero(info["precond"]["_event"]):
            if info["precond"]["event"][i] is not None:
                events.append((int(i), info["precond"]["event"][i]))
        if "episode" in info["precond"]:
            episodes += int(info["precond"]["_episode"].sum())
    return events, episodes, masks


@pytest.mark.parametrize("vector", VECTORS, ids=lambda c: c.__name__)
@pytest.mark.parametrize("placement", ["baseline", "sv", "se", "sl"])
def test_minigrid_placements_run_in_both_vector_envs(vector, placement):
    vec = MaskedVectorEnv(vector([lambda: om.make_env(placement)] * 2))
    try:
        n = int(vec.single_action_space.n)
        events, episodes, masks = _rollout(vec, n, 300)
    finally:
        vec.close()
    assert masks[0].shape == (2, 7) and masks[0].dtype == bool
    assert events, "random actions fire structural actions on ObstructedMaze"
    assert all(ev.env_index == i for i, ev in events)  # every trace event names its sub-env
    if placement in ("sv", "se"):
        assert not any(ev.kind == "illegal" for _, ev in events)


def test_sync_and_async_give_the_same_trajectory():
    out = []
    for vector in VECTORS:
        vec = MaskedVectorEnv(vector([lambda: Verifier(KeyDoorLine(max_steps=15), key_door_bn())] * 3))
        try:
            events, episodes, masks = _rollout(vec, 5, 60, seed=3)
        finally:
            vec.close()
        out.append(([(i, e.step, e.kind, e.executed_action) for i, e in events], episodes, np.stack(masks)))
    (e1, n1, m1), (e2, n2, m2) = out
    assert e1 == e2 and n1 == n2 > 0 and np.array_equal(m1, m2)


def test_episode_counts_come_back_per_sub_env_at_autoreset():
    vec = MaskedVectorEnv(gym.vector.SyncVectorEnv([lambda: Enforcer(KeyDoorLine(max_steps=5), key_door_bn())] * 2))
    vec.reset(seed=0)
    finished = 0
    for _ in range(12):  # episodes of 5 steps; Gymnasium 1.x resets a finished sub-env on the next step
        _, _, term, trunc, info = vec.step(np.zeros(2, dtype=int))
        if "episode" in info["precond"]:
            finished += int(info["precond"]["_episode"].sum())
            counts = info["precond"]["episode"]  # a dict of per-sub-env arrays, as Gymnasium stacks nested dicts
            assert counts["autofired"].shape == (2,) and np.array_equal(counts["_autofired"], info["precond"]["_episode"])
    assert finished == 4  # steps 5 and 11 end an episode in both sub-envs (step 6 is the autoreset)


def test_a_vector_env_without_a_placement_is_refused():
    with pytest.raises(BNValidationError, match="placement wrapper"):
        MaskedVectorEnv(gym.vector.SyncVectorEnv([lambda: KeyDoorLine()] * 2))
