import gymnasium as gym
import numpy as np
import pytest
from toys import PICKUP, KeyDoorLine, key_door_bn

from precondrl import Enforcer, Observer, Verifier
from precondrl.placements.policies import as_policy


def _episode(env, policy, seed=0):
    obs, _ = env.reset(seed=seed)
    done, ret = False, 0.0
    while not done:
        try:
            mask = env.get_wrapper_attr("action_masks")()
        except AttributeError:  # a raw env has no BN mask
            mask = None
        obs, r, te, tr, _ = env.step(policy(obs, mask))
        ret, done = ret + r, te or tr
    return ret


def test_callable_policies_run_under_sv():
    always_right = as_policy(lambda obs: 1)
    assert _episode(Verifier(KeyDoorLine(), key_door_bn()), always_right) == 1.0  # SV fires pickup and toggle
    assert _episode(KeyDoorLine(), always_right) == 0.0  # without the BN, walking right never opens the door
    with_mask = as_policy(lambda obs, mask: int(np.flatnonzero(mask)[-1]))  # highest legal action
    env = Observer(KeyDoorLine(), key_door_bn())
    env.reset(seed=0)
    assert with_mask(None, env.action_masks()) == 1
    optional = as_policy(lambda obs, deterministic=True: 0 if deterministic is True else 1)  # no mask slot
    assert optional(None, env.action_masks()) == 0


def test_sb3_models_and_maskable_ppo():
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import PPO

    se = Enforcer(gym.wrappers.TimeLimit(KeyDoorLine(max_steps=100), 30), key_door_bn())
    pi = as_policy(PPO("MlpPolicy", se, n_steps=32, batch_size=32, seed=0))
    obs, _ = se.reset(seed=0)
    assert se.action_space.contains(int(pi(obs, None)))
    full = Observer(gym.wrappers.TimeLimit(KeyDoorLine(max_steps=100), 30), key_door_bn())
    mpi = as_policy(MaskablePPO("MlpPolicy", full, n_steps=32, batch_size=32, seed=0), deterministic=False)
    obs, _ = full.reset(seed=0)
    for _ in range(20):  # with the mask passed, an illegal structural action is never chosen at the start
        assert int(mpi(obs, full.action_masks())) != PICKUP


def test_bad_policy_object():
    with pytest.raises(TypeError, match="cannot use"):
        as_policy(42)
