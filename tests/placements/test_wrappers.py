import gymnasium as gym
import numpy as np
import pytest
from core.test_bn import random_bn
from hypothesis import given, settings
from hypothesis import strategies as st
from toys import LEFT, NOOP, PICKUP, RIGHT, TOGGLE, BitsEnv, KeyDoorLine, assert_replay_legal, key_door_bn, random_episodes

from precondrl import (
    ActionSpaceMismatchError,
    BNValidationError,
    Enforcer,
    Gate,
    InvalidActionError,
    JsonlTracer,
    MemoryTracer,
    Observer,
    PreconditionBN,
    PreconditionFeatures,
    Predicate,
    State,
    StructuralAction,
    Verifier,
)


@settings(max_examples=60, deadline=None)
@given(random_bn(), st.integers(0, 10**6), st.sampled_from(["sv", "se"]))
def test_sv_and_se_never_fire_an_illegal_structural_action(bn, seed, placement):
    # a BN without noop_action falls back to a drawn navigation action under SV
    raw = BitsEnv(5, bn.n_actions, horizon=7)
    env = Verifier(raw, bn) if placement == "sv" else Enforcer(raw, bn)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(40):
        _, _, term, trunc, info = env.step(int(rng.integers(env.action_space.n)))
        assert info["action_mask"][list(bn.navigation)].all()
        if term or trunc:
            assert "episode" in info["precond"]
            env.reset()
    assert_replay_legal(bn, raw.log, set(raw.episode_starts))


def test_observer_lets_illegal_actions_through_and_traces_them():
    tr = MemoryTracer()
    env = Observer(KeyDoorLine(), key_door_bn(), tracer=tr)
    env.reset(seed=0)
    _, _, _, _, info = env.step(TOGGLE)  # not at the door
    assert info["precond"]["event"].kind == "illegal" and env.unwrapped.received == [TOGGLE]
    assert env.episode_counts["illegal"] == 1 and tr.events[0].legal is False


def test_sv_blocks_and_autofires():
    tr = MemoryTracer()
    raw = KeyDoorLine()
    env = Verifier(raw, key_door_bn(), tracer=tr)
    env.reset(seed=0)
    _, _, _, _, info = env.step(TOGGLE)  # illegal -> blocked -> noop
    e = info["precond"]["event"]
    assert e.kind == "blocked" and e.executed_action == NOOP and e.blocked == ("toggle_door",)
    env.step(RIGHT)
    _, _, _, _, info = env.step(RIGHT)  # now at the key; nav proposal
    assert info["precond"]["active_subgoal"] == "key_held"
    _, _, _, _, info = env.step(RIGHT)  # unique legal pickup -> auto-fired instead of moving
    e = info["precond"]["event"]
    assert e.kind == "autofired" and e.executed_action == PICKUP and e.rules == {"pickup_key": "at_key & ~has_key"}
    assert e.values["at_key"] and not e.values["has_key"]
    assert raw.received == [NOOP, RIGHT, RIGHT, PICKUP] and raw.has_key == 1
    _, _, _, _, info = env.step(PICKUP)  # pickup again is illegal now: blocked
    assert info["precond"]["event"].kind == "blocked"


def test_sv_passes_a_legal_structural_proposal():
    env = Verifier(KeyDoorLine(), key_door_bn())
    env.reset(seed=0)
    env.step(RIGHT)
    env.step(RIGHT)
    _, _, _, _, info = env.step(PICKUP)
    assert info["precond"]["event"].kind == "fired" and env.unwrapped.has_key == 1


def _two_legal_bn():
    return PreconditionBN(
        n_actions=4,
        states=[State("x", lambda o: o)],
        predicates=[Predicate("p", ("x",), lambda x: x[..., 0] > 0)],
        structural=[StructuralAction("a", 2, "p"), StructuralAction("b", 3, "p")],
        navigation=(0,),
        noop_action=1,
    )


def test_several_legal_sv_ambiguous_se_first():
    class Ones(BitsEnv):
        def reset(self, **kw):
            o, i = super().reset(**kw)
            self.obs[:] = 1
            return self.obs.copy(), i

        def step(self, a):
            o, r, te, tr, i = super().step(a)
            self.obs[:] = 1
            return self.obs.copy(), r, te, tr, i

    bn = _two_legal_bn()
    sv = Verifier(Ones(1, 4), bn)
    sv.reset(seed=0)
    _, _, _, _, info = sv.step(0)
    assert info["precond"]["event"].kind == "ambiguous" and sv.unwrapped.log[-1][1] == 0
    se = Enforcer(Ones(1, 4), bn)
    se.reset(seed=0)
    _, _, _, _, info = se.step(0)
    e = info["precond"]["event"]
    assert e.kind == "autofired" and e.executed_action == 2
    assert Gate(bn).candidates(se.evaluation) == (0, 1)


def test_no_structural_legal_passes_navigation():
    env = Enforcer(KeyDoorLine(), key_door_bn())
    env.reset(seed=0)
    _, _, _, _, info = env.step(1)  # RIGHT
    assert info["precond"]["event"] is None and env.unwrapped.received == [RIGHT]


def test_enforcer_space_masks_and_errors():
    env = Enforcer(KeyDoorLine(), key_door_bn())
    assert env.action_space == gym.spaces.Discrete(2)
    with pytest.raises(gym.error.ResetNeeded):
        env.action_masks()
    env.reset(seed=0)
    assert env.action_masks().tolist() == [True, True, False, False, False]
    with pytest.raises(InvalidActionError, match="navigation index"):
        env.step(2)
    sv = Verifier(KeyDoorLine(), key_door_bn())
    with pytest.raises(gym.error.ResetNeeded):
        sv.step(0)
    sv.reset(seed=0)
    with pytest.raises(InvalidActionError, match="out of range"):
        sv.step(9)


def test_wrapper_on_mismatched_env_raises():
    with pytest.raises(ActionSpaceMismatchError, match="Discrete\\(5\\)"):
        Enforcer(gym.make("CartPole-v1"), key_door_bn())
    with pytest.raises(ActionSpaceMismatchError):
        Enforcer(gym.make("Pendulum-v1"), key_door_bn())


def test_se_random_policy_solves_more_than_raw_random():
    se = np.mean(np.array(random_episodes(Enforcer(KeyDoorLine(), key_door_bn()), 2, 100)) > 0)
    raw = np.mean(np.array(random_episodes(KeyDoorLine(), 5, 100)) > 0)
    assert se > raw + 0.2, (se, raw)


def test_features_wrapper_and_jsonl_trace(tmp_path):
    path = tmp_path / "t.jsonl"
    with JsonlTracer(path) as tr:
        env = PreconditionFeatures(Enforcer(KeyDoorLine(), key_door_bn(), tracer=tr), include="all")
        obs, _ = env.reset(seed=0)
        assert set(obs) == {"obs", "precond"} and obs["precond"].shape == (4 + 2 + 3,)
        for _ in range(3):
            obs, *_ = env.step(1)
    import json

    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines and lines[0]["kind"] == "autofired" and lines[0]["structural"] == ["pickup_key"]
    assert obs["precond"][2] == 1.0  # has_key now
    with pytest.raises(BNValidationError, match="Observer"):
        PreconditionFeatures(KeyDoorLine())


@pytest.mark.expensive
def test_se_works_unchanged_with_sb3_ppo_and_dqn():
    from stable_baselines3 import DQN, PPO

    for algo in (PPO, DQN):
        env = Enforcer(gym.wrappers.TimeLimit(KeyDoorLine(max_steps=1000), 40), key_door_bn())
        kw = dict(n_steps=64, batch_size=32) if algo is PPO else dict(learning_starts=32, buffer_size=500)
        model = algo("MlpPolicy", env, seed=0, verbose=0, **kw)
        model.learn(256)
        a, _ = model.predict(env.reset(seed=1)[0])
        assert env.action_space.contains(int(a))
        received = env.unwrapped.received
        assert PICKUP in received or TOGGLE in received or len(received) > 0


@pytest.mark.expensive
def test_maskable_ppo_reads_action_masks_through_wrappers():
    from sb3_contrib import MaskablePPO
    from sb3_contrib.common.maskable.utils import get_action_masks
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([lambda: gym.wrappers.TimeLimit(Observer(KeyDoorLine(), key_door_bn()), 40)])
    model = MaskablePPO("MlpPolicy", venv, n_steps=64, batch_size=32, seed=0, verbose=0)
    model.learn(128)
    venv.reset()
    assert get_action_masks(venv).tolist() == [[True, True, False, False, False]]


def test_sv_block_only_mode_never_autofires():
    raw = KeyDoorLine()
    env = Verifier(raw, key_door_bn(), autofire=False)
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, _, info = env.step(RIGHT)  # reaches the key: with auto-fire this step would pick it up
    assert raw.has_key == 0 and info["precond"]["event"] is None
    _, _, _, _, info = env.step(TOGGLE)  # still blocks illegal structural actions
    assert info["precond"]["event"].kind == "blocked" and raw.received[-1] == NOOP


def test_sv_on_block_mode_fires_only_in_place_of_a_blocked_proposal():
    raw = KeyDoorLine()
    env = Verifier(raw, key_door_bn(), autofire="on_block")
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, _, info = env.step(RIGHT)  # the third one leaves the key: navigation is left alone
    assert raw.has_key == 0 and info["precond"]["event"] is None
    env.step(LEFT)  # back at the key
    _, _, _, _, info = env.step(TOGGLE)  # illegal here: replaced by the unique legal pickup
    e = info["precond"]["event"]
    assert e.kind == "autofired" and e.blocked == ("toggle_door",) and raw.received[-1] == PICKUP
    with pytest.raises(ValueError, match="on_block"):
        Verifier(KeyDoorLine(), key_door_bn(), autofire="sometimes")


def test_fire_when_holds_back_the_verifiers_initiative_only():
    bn = key_door_bn(pickup_fire_when="door_open")  # never true at the key: never auto-picked
    raw = KeyDoorLine()
    env = Verifier(raw, bn)
    env.reset(seed=0)
    for _ in range(3):
        _, _, _, _, info = env.step(RIGHT)  # on the key: the default BN would auto-fire the pickup here
    assert raw.has_key == 0 and info["precond"]["event"] is None
    env.step(LEFT)
    _, _, _, _, info = env.step(PICKUP)  # a legal proposal still passes
    assert info["precond"]["event"].kind == "fired" and raw.has_key == 1
    se_raw = KeyDoorLine()
    se = Enforcer(se_raw, bn)  # SE's policy cannot pick up: the BN fires wherever the rule holds
    se.reset(seed=0)
    for _ in range(3):
        se.step(1)
    assert se_raw.has_key == 1 and se_raw.received[-1] == PICKUP


def test_wrappers_record_their_own_arguments_by_reference(tmp_path):
    # gym.make(env.spec) must rebuild the same placement (e.g. SV without auto-firing stays that way),
    # and a user's tracer holding an open file must not be deep-copied
    bn = PreconditionBN(n_actions=2, states=[State("x", lambda o: o[..., 0])],
                        predicates=[Predicate("right", ("x",), lambda x: x > 0)],
                        structural=[StructuralAction("push", 1, "right")], navigation=(0,), noop_action=0)

    class FileTracer:
        def __init__(self, fh):
            self.fh = fh

        def record(self, event):
            self.fh.write(event.kind + "\n")

    with open(tmp_path / "t.txt", "w") as fh:
        tracer = FileTracer(fh)
        sv = Verifier(gym.make("CartPole-v1"), bn, autofire=False, tracer=tracer)
        se = Enforcer(gym.make("CartPole-v1"), bn, on_ambiguous="skip", tracer=tracer)
        remade_sv, remade_se = gym.make(sv.spec), gym.make(se.spec)
    assert isinstance(remade_sv, Verifier) and remade_sv._gate.autofire is False
    assert isinstance(remade_se, Enforcer) and remade_se._gate.on_ambiguous == "skip"
    assert remade_sv.tracer is tracer and remade_sv.bn is bn


class _Slide(gym.Env[np.ndarray, np.ndarray]):
    """A gripper sliding from x = 1 towards 0 by 0.05 a step; action (dx, grip), grip < 0 closes."""

    observation_space = gym.spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x, self.closed = 1.0, 0.0
        return np.array([self.x, self.closed], dtype=np.float32), {}

    def step(self, action):
        self.x -= 0.05
        self.closed = float(action[1] < 0)
        return np.array([self.x, self.closed], dtype=np.float32), 0.0, False, False, {}


def _slide_bn(fire_when):
    return PreconditionBN(n_actions=2, states=[State("x", lambda o: o[..., 0]), State("c", lambda o: o[..., 1])],
                          predicates=[Predicate("near", ("x",), lambda x: np.abs(x) < 0.32),
                                      Predicate("at", ("x",), lambda x: np.abs(x) < 0.12),
                                      Predicate("closed", ("c",), lambda c: c > 0.5)],
                          structural=[StructuralAction("grasp", 1, "near & ~closed", fire_when=fire_when)],
                          navigation=(0,))


def _first_close(env, grip=1.0, steps=20):
    """Slide with the policy's grip value; the step and event kind of the first closing."""
    env.reset(seed=0)
    for t in range(steps):
        _, _, _, _, info = env.step(np.array([0.0, grip], dtype=np.float32)[: env.action_space.shape[0]])
        if info["precond"]["executed_action"][1] < 0:
            return t, info["precond"]["event"].kind
    return None, None


def test_compound_fire_when_holds_back_the_verifiers_initiative_only():
    from precondrl.placements.compound import CompoundEnforcer, CompoundVerifier, SlotSpec

    slot = SlotSpec("grasp", index=1, hold="closed")
    # step t decides on x = 1 - 0.05 t: 'near' from t = 14 (x = 0.3), 'at' from t = 18 (x = 0.1)
    assert _first_close(CompoundVerifier(_Slide(), _slide_bn(None), slot)) == (14, "autofired")
    assert _first_close(CompoundVerifier(_Slide(), _slide_bn("at"), slot)) == (18, "autofired")
    assert _first_close(CompoundVerifier(_Slide(), _slide_bn("at"), slot), grip=-1.0) == (14, "fired")  # a request passes
    assert _first_close(CompoundEnforcer(_Slide(), _slide_bn("at"), slot)) == (14, "autofired")  # SE ignores fire_when


# -- SV on a BN without a no-op action

def _blocked_runs(env, steps=6):
    """Propose an illegal toggle at the start of the corridor; return what ran in its place."""
    env.reset(seed=5)
    ran = []
    for _ in range(steps):
        _, _, _, _, info = env.step(TOGGLE)
        assert info["precond"]["event"].kind == "blocked"
        ran.append(info["precond"]["event"].executed_action)
    return ran


def test_sv_without_noop_falls_back_to_a_seeded_navigation_action():
    bn = key_door_bn(noop_action=None)
    ran = _blocked_runs(Verifier(KeyDoorLine(), bn, autofire=False))
    assert set(ran) <= {LEFT, RIGHT} and len(set(ran)) == 2  # drawn, not one fixed action
    assert _blocked_runs(Verifier(KeyDoorLine(), bn, autofire=False)) == ran  # same reset seed, same draws
    env = Verifier(KeyDoorLine(), bn, autofire=False, fallback=LEFT)  # an explicit, memoised fallback
    assert _blocked_runs(env) == [LEFT] * 6


def test_sv_policy_fallback_runs_the_policys_best_non_structural_action():
    from precondrl.placements.wrappers import policy_fallback

    seen = []

    def scores(obs):
        seen.append(obs.copy())
        return np.array([0.2, 0.5, 0.1, 0.9, 0.0])  # toggle first, then right

    env = Verifier(KeyDoorLine(), key_door_bn(noop_action=None), autofire=False, fallback=policy_fallback(scores))
    assert _blocked_runs(env, 3) == [RIGHT] * 3
    assert np.allclose(seen[-1], [2 / 7, 0, 0])  # it was asked about the observation the proposal was made on


def test_sv_fallbacks_that_cannot_work_are_refused_with_the_fix():
    bn = key_door_bn(noop_action=None)
    with pytest.raises(BNValidationError, match="noop_action"):
        Verifier(KeyDoorLine(), bn, fallback="noop")
    with pytest.raises(BNValidationError, match="fires nothing structural"):
        Verifier(KeyDoorLine(), bn, fallback=TOGGLE)
    with pytest.raises(BNValidationError, match="fallback must be"):
        Verifier(KeyDoorLine(), bn, fallback="nearest")
    env = Verifier(KeyDoorLine(), bn, autofire=False, fallback=lambda obs, ev, proposed: PICKUP)
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match="structural action"):
        env.step(TOGGLE)


def test_compound_verifier_lets_the_policy_release_only_with_release():
    from precondrl.placements.compound import CompoundVerifier, SlotSpec

    def opened_after_closing(release):
        env = CompoundVerifier(_Slide(), _slide_bn(None), SlotSpec("grasp", index=1, hold="closed", release=release))
        env.reset(seed=0)
        for _ in range(16):  # auto-fired at step 14: closed, so only ``hold`` keeps firing
            env.step(np.array([0.0, -1.0], dtype=np.float32))
        _, _, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))  # the policy asks to open
        return info["precond"]["executed_action"][1] > 0

    assert opened_after_closing(True) and not opened_after_closing(False)


def test_a_release_ends_the_firing_so_the_window_does_not_close_again():
    from precondrl.placements.compound import CompoundVerifier, SlotSpec

    bn = PreconditionBN(n_actions=2, states=[State("x", lambda o: o[..., 0]), State("c", lambda o: o[..., 1])],
                        predicates=[Predicate("near", ("x",), lambda x: np.abs(x) < 0.32),
                                    Predicate("early", ("x",), lambda x: x > 0.17),
                                    Predicate("closed", ("c",), lambda c: c > 0.5)],
                        structural=[StructuralAction("grasp", 1, "near & early & ~closed")], navigation=(0,))
    env = CompoundVerifier(_Slide(), bn, SlotSpec("grasp", index=1, hold="closed", keep="near", window=10, release=True))
    env.reset(seed=0)
    grips = [1.0] * 14 + [-1.0, -1.0, 1.0, 1.0, 1.0]  # closes at step 14 (x = 0.3), lets go at 16 (x = 0.2)
    executed = [env.step(np.array([0.0, g], dtype=np.float32))[4]["precond"]["executed_action"][1] for g in grips]
    assert executed[14:] == [-1.0, -1.0, 1.0, 1.0, 1.0]  # the rule no longer holds at 17: the window stays shut
