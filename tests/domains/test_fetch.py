import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("gymnasium_robotics")

from precondrl import ActionSpaceMismatchError, InvalidActionError, MemoryTracer  # noqa: E402
from precondrl.core.errors import ObservationLayoutError  # noqa: E402
from precondrl.domains.fetch import FetchThresholds, check_observation, make_bn, make_env, make_slot  # noqa: E402
from precondrl.placements.compound import CompoundEnforcer, CompoundVerifier, SlotGate  # noqa: E402


def _obs(grip=(1.3, 0.75, 0.43), block=(1.3, 0.75, 0.425), widths=(0.05, 0.05), goal=(1.4, 0.8, 0.6)):
    o = np.zeros(25)
    o[0:3], o[3:6], o[6:9], o[9:11] = grip, block, np.subtract(block, grip), widths
    return {"observation": o, "achieved_goal": np.array(block), "desired_goal": np.array(goal)}


def test_predicates_on_hand_built_observations():
    bn = make_bn()
    v = bn.evaluate(_obs()).values()
    assert v["gripper_at_block"] and v["fingers_open"] and not v["holding"] and v["reached"]
    assert bn.evaluate(_obs()).legal.tolist() == [True]  # rho_GRASP = fingers_open & ~holding & reached
    far = bn.evaluate(_obs(grip=(1.2, 0.75, 0.43))).values()
    assert not far["gripper_at_block"] and not far["reached"]
    high = bn.evaluate(_obs(grip=(1.3, 0.75, 0.5))).values()  # above the cube but out of the fingers' reach
    assert not high["gripper_at_block"]
    held = bn.evaluate(_obs(grip=(1.3, 0.75, 0.423), widths=(0.024, 0.024)))
    assert held.values()["holding"] and not held.values()["fingers_open"] and held.legal.tolist() == [False]
    closed_on_nothing = bn.evaluate(_obs(grip=(1.2, 0.75, 0.43), widths=(0.0, 0.0))).values()
    assert not closed_on_nothing["holding"]
    at_goal = bn.evaluate(_obs(block=(1.4, 0.8, 0.6), grip=(1.4, 0.8, 0.6), widths=(0.024, 0.024))).values()
    assert at_goal["block_at_goal"] and at_goal["held_at_goal"] and at_goal["transported"]


def test_thresholds_are_config():
    bn = make_bn(FetchThresholds(tau_reach=0.2))
    assert bn.evaluate(_obs(grip=(1.2, 0.75, 0.43))).values()["gripper_at_block"]


def test_lead_lets_the_zone_be_entered_ahead_along_the_grippers_velocity():
    def at_block(obs, lead):
        th = FetchThresholds(tau_reach=0.03, tau_below=0.02, tau_above=0.025, lead=lead)
        return bool(make_bn(th).evaluate(obs).values()["gripper_at_block"])

    above = _obs(grip=(1.3, 0.75, 0.425 + 0.04))  # 4 cm above the cube's centre: outside the zone
    above["observation"][20:23] = (0.0, 0.0, -0.01)  # descending 1 cm per env step
    assert [at_block(above, n) for n in (0, 1, 2)] == [False, False, True]
    above["observation"][20:23] = (0.0, 0.0, 0.01)  # rising: never enters it
    assert not at_block(above, 6)
    with pytest.raises(ValueError, match="lead"):
        FetchThresholds(lead=-1)


def test_autofire_ahead_off_keeps_the_verifiers_own_closings_inside_the_zone():
    th = FetchThresholds(tau_reach=0.03, tau_below=0.02, tau_above=0.025, lead=2, autofire_ahead=False)
    bn = make_bn(th)
    above = _obs(grip=(1.3, 0.75, 0.425 + 0.04))
    above["observation"][20:23] = (0.0, 0.0, -0.01)
    ev = bn.evaluate(above)
    assert ev.values()["gripper_at_block"] and not ev.values()["gripper_in_zone"]
    assert ev.legal[0] and not ev.fireable[0]  # a request passes; SV does not close here on its own
    assert "gripper_in_zone" not in make_bn(FetchThresholds(lead=2)).predicate_names


def test_autofire_at_goal_off_keeps_the_verifier_from_closing_on_a_cube_in_the_goal():
    obs = _obs(grip=(1.3, 0.75, 0.425))  # at the cube, fingers open: the rule holds
    obs["desired_goal"][:] = obs["observation"][3:6]  # ... and the cube lies in the goal
    for th in (FetchThresholds(autofire_at_goal=False),
               FetchThresholds(lead=2, autofire_ahead=False, autofire_at_goal=False)):
        ev = make_bn(th).evaluate(obs)
        assert ev.legal[0] and not ev.fireable[0]  # a request passes; SV does not close here on its own
    obs["desired_goal"][2] += 0.2  # the goal elsewhere: SV may close
    assert make_bn(FetchThresholds(autofire_at_goal=False)).evaluate(obs).fireable[0]
    assert make_bn(FetchThresholds()).structural[0].fire_when is None


def test_wrong_observation_layout_and_action_shape_raise():
    with pytest.raises(ObservationLayoutError, match="25"):
        check_observation({"observation": np.zeros(10), "achieved_goal": np.zeros(3), "desired_goal": np.zeros(3)})
    with pytest.raises(ObservationLayoutError, match="dict"):
        check_observation(np.zeros(25))
    env = make_env("se")
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match=r"expected \(3,\)"):
        env.step(np.zeros(4))
    import gymnasium as gym

    with pytest.raises(ActionSpaceMismatchError):
        CompoundEnforcer(gym.make("CartPole-v1"), make_bn(), make_slot())


def _scripted(obs, ev):
    x = obs["observation"]
    grip, blk, goal = x[0:3], x[3:6], obs["desired_goal"]
    v = ev.values()
    if v["holding"]:
        tgt = goal
    elif v["gripper_at_block"]:
        tgt = grip  # hold still: the BN closes the gripper
    else:
        tgt = blk + np.array([0, 0, 0.04]) if np.linalg.norm(grip[:2] - blk[:2]) > 0.01 else blk
    return np.clip((tgt - grip) * 10, -1, 1)


WIDE_ZONE = FetchThresholds(tau_reach=0.04, tau_below=0.03, tau_above=0.02)  # the grasp zone x2 (SV pilot)


@pytest.mark.expensive
@pytest.mark.parametrize("thresholds", [FetchThresholds(), WIDE_ZONE], ids=["default", "wide-zone"])
def test_scripted_controller_with_se_gripper_picks_and_places(thresholds):
    tracer = MemoryTracer()
    env = make_env("se", tracer=tracer, thresholds=thresholds)
    wins, episodes = 0, 20
    ungrounded = 0
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(_scripted(obs, env.evaluation))
            done = term or trunc
        wins += info["is_success"]
        ungrounded += info["precond"]["episode"]["slot_fire_ungrounded"]
    assert wins / episodes >= 0.9
    assert ungrounded == 0 and tracer.counts()["illegal"] == 0 and tracer.counts()["autofired"] >= episodes


@pytest.mark.expensive
@pytest.mark.parametrize("hover", [0.0, 0.04])
def test_se_targets_turn_pick_and_place_into_reaching(hover):
    """With g*'s target as the goal, a controller that only moves the gripper to it solves the task."""
    env = make_env("se_targets", thresholds=FetchThresholds(hover=hover))
    wins, episodes = 0, 20
    for ep in range(episodes):
        obs, _ = env.reset(seed=ep)
        done = False
        while not done:
            action = np.clip((obs["desired_goal"] - obs["achieved_goal"]) * 10, -1, 1).astype(np.float32)
            obs, reward, term, trunc, info = env.step(action)
            assert reward == env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            done = term or trunc
        wins += info["is_success"]
    assert wins / episodes >= 0.9


def test_subgoal_targets_validate_their_inputs():
    from precondrl.core.errors import BNValidationError
    from precondrl.domains.fetch import make_targets
    from precondrl.placements.targets import SubgoalTargets

    inner = make_env("se")
    targets = make_targets()
    with pytest.raises(BNValidationError, match="no target for subgoal"):
        SubgoalTargets(inner, {k: v for k, v in targets.items() if k != "grasped"}, lambda o: o, 0.01)
    with pytest.raises(BNValidationError, match="placement wrapper"):
        SubgoalTargets(make_env("raw"), targets, lambda o: o, 0.01)
    with pytest.raises(ValueError, match="distance_threshold"):
        SubgoalTargets(inner, targets, lambda o: o, 0.0)
    with pytest.raises(ValueError, match="exactly one"):
        SubgoalTargets(inner, targets, lambda o: o)


def test_hover_target_approaches_the_cube_from_above():
    from precondrl.domains.fetch import make_targets

    reach = make_targets(FetchThresholds(hover=0.04, align=0.02))["reached"]
    block = (1.3, 0.75, 0.425)
    far = _obs(grip=(1.33, 0.75, 0.425), block=block)  # beside the cube, 3 cm off in x
    above = _obs(grip=(1.31, 0.75, 0.47), block=block)  # 1 cm off in xy: come down
    assert reach(far) == pytest.approx([1.3, 0.75, 0.465])
    assert reach(above) == pytest.approx(block)
    batch = {k: np.stack([far[k], above[k]]) for k in far}
    assert reach(batch) == pytest.approx(np.array([[1.3, 0.75, 0.465], block]))
    assert make_targets()["reached"](far) == pytest.approx(block)  # hover=0: the cube itself
    with pytest.raises(ValueError, match="hover"):
        FetchThresholds(hover=-0.01)
    with pytest.raises(ValueError, match="align"):
        FetchThresholds(hover=0.04, align=0.01)


def test_reaching_the_block_target_is_exactly_a_legal_grasp_zone():
    from precondrl.domains.fetch import target_within

    bn, within = make_bn(), target_within()
    block = np.array([1.3, 0.75, 0.425])
    rng = np.random.default_rng(0)
    for off in rng.uniform(-0.03, 0.03, size=(300, 3)):
        ev = bn.evaluate(_obs(grip=tuple(block + off), block=tuple(block), widths=(0.05, 0.05)))
        assert bool(within(block + off, block)) == bool(ev.values()["gripper_at_block"]) == bool(ev.legal[0])


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3), st.floats(0.0, 0.05), st.floats(0.0, 0.05),
       st.floats(-1, 1), st.integers(0, 6))
def test_sv_and_se_never_close_on_nothing(offset, w1, w2, proposal, timer):
    """Over random observations: the gate closes only where the rule, holding, or the window at the block allow."""
    bn, slot = make_bn(), make_slot()
    block = np.array([1.3, 0.75, 0.425])
    ev = bn.evaluate(_obs(grip=tuple(block + offset), block=tuple(block), widths=(w1, w2)))
    gate = SlotGate(bn, slot)
    gate.timer = timer
    fire, reason = gate.decide(ev)
    v = ev.values()
    if fire:
        assert ev.legal[0] or v["holding"] or (reason == "window" and v["reached"])
        assert v["reached"] or v["holding"]  # never at nothing
    if not v["reached"] and not v["holding"]:
        assert not fire


def test_verifier_overrides_the_gripper_and_traces():
    tracer = MemoryTracer()
    env = make_env("sv", tracer=tracer)
    assert isinstance(env, CompoundVerifier) and env.action_space.shape == (4,)
    obs, _ = env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0, 0, 0, -1.0]))  # close far from the cube: blocked, opened instead
    assert info["precond"]["event"].kind == "blocked" and info["precond"]["executed_action"][3] == 1.0


@pytest.mark.expensive
def test_sl_head_learns_the_grasp_and_stands_still_while_closing():
    """SL (with g* targets): P_psi learns GRASP from the BN labels on scripted reaching, then closes
    the gripper by itself, with no mask, and the arm stands still for the first steps of a closing."""
    train = make_env("sl_targets", seed=0)
    head = train.get_wrapper_attr("head")

    def reach(obs):
        return np.clip((obs["desired_goal"] - obs["achieved_goal"]) * 10, -1, 1).astype(np.float32)

    for ep in range(12):
        obs, _ = train.reset(seed=ep)
        done = False
        while not done:
            obs, _, term, trunc, _ = train.step(reach(obs))
            done = term or trunc
    tracer = MemoryTracer()
    env = make_env("sl_targets", sl_head=head, sl_training=False, tracer=tracer)
    wins, still_steps = 0, 0
    for ep in range(10):
        obs, _ = env.reset(seed=100 + ep)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(reach(obs))
            ex = info["precond"]["executed_action"]
            still_steps += int(ex[3] < 0 and not np.any(ex[:3]))
            done = term or trunc
        wins += info["is_success"]
    assert wins >= 7
    assert still_steps > 0 and tracer.counts()["illegal"] <= 2
