"""Gymnasium's own checker on every placement env of every domain, and no returned object reused."""

import itertools
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import data_shares_objects

from precondrl.domains import astoria
from precondrl.domains import obstructed_maze as om

OM = ("baseline", "maskable_ppo", "sv", "sv_block", "se", "sl")
TAXI = ("baseline", "sv", "se", "sl")
FETCH = ("baseline", "sv", "se", "se_targets", "sl", "sl_targets")


def _taxi(placement):
    return astoria.make_env(placement, graph="astoria-zone7")


def _fetch(placement):
    pytest.importorskip("gymnasium_robotics")
    from precondrl.domains import fetch

    return fetch.make_env(placement)


CASES = ([("minigrid-om-1dlh", om.make_env, p) for p in OM] + [("astoria-taxi", _taxi, p) for p in TAXI]
         + [("fetch-pick-place", _fetch, p) for p in FETCH])


@pytest.mark.parametrize(("domain", "make", "placement"), CASES, ids=[f"{d}-{p}" for d, _, p in CASES])
def test_check_env_passes_on_every_placement_env(domain, make, placement):
    env = make(placement)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "the env is wrapped" and Fetch's infinite Box bounds: warnings, not failures
        check_env(env, skip_render_check=True)


@pytest.mark.parametrize("placement", ["baseline", "sv", "se", "sl"])
def test_no_observation_or_info_of_a_long_rollout_aliases_another(placement):
    """Memoised masks and info dicts are copied out: a caller may keep and edit every step's data."""
    env = om.make_env(placement)
    env.action_space.seed(0)
    kept = [env.reset(seed=0)]
    for _ in range(150):
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        kept.append((obs, info))
        if term or trunc:
            kept.append(env.reset())
    for (o1, i1), (o2, i2) in itertools.combinations(kept, 2):
        assert not data_shares_objects(o1, o2) and not data_shares_objects(i1, i2)
    # editing what was returned changes nothing the wrapper returns later
    kept[-1][1]["action_mask"][:] = False
    kept[-1][1]["precond"]["active_subgoal"] = "edited"
    _, _, _, _, info = env.step(env.action_space.sample())
    assert info["action_mask"].any() and info["precond"]["active_subgoal"] != "edited"
    assert np.array_equal(info["action_mask"], env.get_wrapper_attr("action_masks")())
