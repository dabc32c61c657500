"""check_bn / ``precondrl check-bn``: planted unsound, incomplete and dead rules are caught; the domains' BNs pass."""

import json

import numpy as np
import pytest
from toys import LEFT, NOOP, PICKUP, RIGHT, TOGGLE, KeyDoorLine

from precondrl import PreconditionBN, Predicate, State, StructuralAction, Subgoal, check_bn
from precondrl.cli import main
from precondrl.experiments.check_bn import CheckBNError, check_domain


def door_bn(pickup="at_key & ~has_key", toggle="at_door & has_key & ~door_open", door_subgoal="door_open",
            effects=True):
    """The KeyDoorLine BN with effects; each rule and the door subgoal can be replaced by a planted bug."""
    return PreconditionBN(
        name="key-door-line", n_actions=5,
        states=[State("pos", lambda o: np.rint(o[..., 0] * 7)), State("inv", lambda o: o[..., 1:3])],
        predicates=[Predicate("at_key", ("pos",), lambda p: p == KeyDoorLine.KEY),
                    Predicate("at_door", ("pos",), lambda p: p == KeyDoorLine.DOOR),
                    Predicate("has_key", ("inv",), lambda i: i[..., 0] > 0.5),
                    Predicate("door_open", ("inv",), lambda i: i[..., 1] > 0.5)],
        subgoals=[Subgoal("key_held", "has_key", latch=True), Subgoal("door_opened", door_subgoal, latch=True)],
        structural=[StructuralAction("pickup_key", PICKUP, pickup, serves="key_held", effect="has_key" if effects else None),
                    StructuralAction("toggle_door", TOGGLE, toggle, serves="door_opened",
                                     effect="door_open" if effects else None)],
        navigation=(LEFT, RIGHT), noop_action=NOOP)


def by_name(report):
    return {a.name: a for a in report.actions}


def test_a_correct_bn_is_sound_complete_and_alive():
    report = check_bn(KeyDoorLine, door_bn(), episodes=30, seed=0)
    acts = by_name(report)
    for a in acts.values():
        assert a.ran_rule_true > 0 and a.ran_rule_false > 0 and a.effect_followed == a.ran_rule_true
        assert a.sound is True and a.complete is True and not a.dead and a.se_fired > 0
    assert report.ok and report.exit_code == 0 and "OK: every rule sound" in report.format_text()


def test_a_planted_unsound_rule_is_caught_with_its_counter_example():
    report = check_bn(KeyDoorLine, door_bn(toggle="at_door"), episodes=30, seed=0)  # forgets the key
    a = by_name(report)["toggle_door"]
    assert a.sound is False and a.unsound > 0 and report.unsound == ("toggle_door",) and report.exit_code == 1
    ex = a.first_unsound
    assert ex.values_before["at_door"] and not ex.values_before["has_key"] and not ex.values_after["door_open"]
    assert "'at_door' is true" in ex.explanation and "'door_open' did not hold" in ex.explanation
    # the counter-example replays: the same seed and the recorded observation
    assert np.allclose(ex.observation, [5 / 7, 0.0, 0.0], atol=1e-6) and ex.seed == report.seed + ex.episode
    assert by_name(report)["pickup_key"].sound is True
    assert "UNSOUND" in report.format_text() and "FAIL: unsound toggle_door" in report.format_text()


def test_a_planted_incomplete_rule_is_reported_but_not_failed():
    report = check_bn(KeyDoorLine, door_bn(pickup="at_key & ~has_key & door_open"), episodes=30, seed=0)
    a = by_name(report)["pickup_key"]
    assert a.complete is False and a.incomplete == a.effect_appeared > 0
    ex = a.first_incomplete
    assert ex.values_before["at_key"] and not ex.values_before["door_open"] and ex.values_after["has_key"]
    assert a.sound is None  # its rule never held, so soundness is untested, not proved
    assert report.incomplete == ("pickup_key",) and report.untested == ("pickup_key",) and report.ok


def test_a_subgoal_written_as_the_precondition_makes_the_action_dead():
    """The DoorKey mistake: ``door_opened`` = the toggle's own precondition, so g* has passed it whenever it is legal."""
    report = check_bn(KeyDoorLine, door_bn(door_subgoal="at_door & has_key"), episodes=30, seed=0)
    a = by_name(report)["toggle_door"]
    assert a.sound is True  # the rule itself is right; SE just never fires it
    assert a.dead and a.se_rule_held > 0 and a.se_fired == 0 and a.se_served_held == a.se_rule_held
    assert "'door_opened' already held" in a.dead_reason and report.dead == ("toggle_door",) and report.exit_code == 1
    se_runs = [r for r in report.runs if r.placement == "se"]
    assert se_runs and all(r.solved == 0 for r in se_runs)  # the 0 % success the check explains


class MaskedKeyDoor(KeyDoorLine):
    """KeyDoorLine that publishes its own legality: pickup at the key without it, toggle at the door with the key."""

    def _mask(self):
        m = np.ones(5, dtype=bool)
        m[PICKUP] = self.pos == self.KEY and not self.has_key
        m[TOGGLE] = self.pos == self.DOOR and bool(self.has_key)  # toggling closes an open door too
        return m

    def reset(self, **kw):
        obs, info = super().reset(**kw)
        return obs, {**info, "action_mask": self._mask()}

    def step(self, action):
        obs, r, te, tr, info = super().step(action)
        return obs, r, te, tr, {**info, "action_mask": self._mask()}


def test_the_envs_own_action_mask_is_compared():
    report = check_bn(MaskedKeyDoor, door_bn(toggle="at_door", effects=False), episodes=20, seed=0)
    assert report.env_mask
    a = by_name(report)["toggle_door"]
    assert a.mask_steps > 0 and a.mask_unsound > 0 and a.sound is False  # rule holds where the env forbids it
    assert "action_mask" in a.first_mask_unsound.explanation
    strict = by_name(check_bn(MaskedKeyDoor, door_bn(effects=False), episodes=20, seed=0))
    assert strict["toggle_door"].sound is True  # never allows what the env forbids ...
    assert strict["toggle_door"].mask_incomplete > 0  # ... but forbids closing the open door, which the env allows
    assert strict["pickup_key"].sound is True and strict["pickup_key"].complete is True


def test_same_seed_same_report_and_bad_arguments():
    a = check_bn(KeyDoorLine, door_bn(toggle="at_door"), episodes=10, seed=3).to_dict()
    b = check_bn(KeyDoorLine, door_bn(toggle="at_door"), episodes=10, seed=3).to_dict()
    assert a == b and json.loads(json.dumps(a)) == a
    with pytest.raises(CheckBNError, match="episodes must be a positive int"):
        check_bn(KeyDoorLine, door_bn(), episodes=0)
    with pytest.raises(CheckBNError, match="compound"):
        check_bn(KeyDoorLine, door_bn(), episodes=1, effect_window=3)


def test_the_taxi_bn_is_sound_and_complete_and_the_cli_writes_its_report(tmp_path, capsys):
    pytest.importorskip("networkx")
    out = tmp_path / "check" / "astoria-taxi.json"
    assert main(["check-bn", "astoria-taxi", "--episodes", "4", "--env-set", "graph=astoria-zone7", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["ok"] and (tmp_path / "check" / "astoria-taxi.txt").read_text().startswith("check-bn astoria-taxi")
    for a in data["actions"]:
        assert a["sound"] is True and a["complete"] is True and not a["dead"] and a["ran_rule_true"] > 0
    assert "pickup" in capsys.readouterr().out
    assert main(["check-bn", "astoria-taxi", "--env-set", "colour=red"]) == 2
    assert "unknown --env-set option(s) ['colour']" in capsys.readouterr().err
    assert main(["check-bn", "atari-pong"]) == 2


def test_the_obstructed_maze_bn_is_sound_and_alive():
    pytest.importorskip("minigrid")
    report = check_domain("minigrid-om-1dlh", episodes=4, seed=0)
    assert report.ok and not report.untested
    for a in report.actions:
        assert a.sound is True and a.ran_rule_true > 0 and a.se_fired > 0 and not a.dead, a
    scripted = [r for r in report.runs if r.name == "scripted"][0]
    assert scripted.solved == scripted.episodes  # the scripted solver reaches every stage


@pytest.mark.expensive
def test_the_fetch_grasp_is_sound_within_its_window():
    pytest.importorskip("gymnasium_robotics")
    from precondrl.domains import fetch

    report = check_domain("fetch-pick-place", episodes=3, seed=0)
    (grasp,) = report.actions
    assert report.ok and report.effect_window == fetch.FetchThresholds().window
    assert grasp.sound is True and grasp.ran_rule_true >= 3 and grasp.se_fired >= 3 and not grasp.dead
    # the fingers need more than one step to close on the cube: without the look-ahead the rule looks unsound
    one = check_bn(lambda: fetch.make_env("raw"), fetch.make_bn(), episodes=2, slot=fetch.make_slot(), effect_window=1,
                   scripted=fetch.ScriptedPickPlace())
    assert one.actions[0].sound is False and "'holding' did not hold right after the step" in one.actions[0].first_unsound.explanation


def doorkey_bn(door_subgoal):
    """A MiniGrid DoorKey BN as a new user writes it; ``door_subgoal`` is the rule of its ``door_open`` subgoal."""
    key, door, locked, opened, empty = 5, 4, 2, 0, 1
    return PreconditionBN(
        name="doorkey", n_actions=7, navigation=(0, 1, 2), noop_action=6,
        states=[State("front", lambda o: o["image"][..., 3, 5, :]), State("carried", lambda o: o["image"][..., 3, 6, 0])],
        predicates=[Predicate("front_is_key", ("front",), lambda f: f[..., 0] == key),
                    Predicate("front_is_locked_door", ("front",), lambda f: (f[..., 0] == door) & (f[..., 2] == locked)),
                    Predicate("front_is_open_door", ("front",), lambda f: (f[..., 0] == door) & (f[..., 2] == opened)),
                    Predicate("carrying_key", ("carried",), lambda c: c == key),
                    Predicate("hands_empty", ("carried",), lambda c: c == empty)],
        subgoals=[Subgoal("key_held", "carrying_key", latch=True), Subgoal("door_open", door_subgoal, latch=True)],
        structural=[StructuralAction("pickup_key", 3, "front_is_key & hands_empty", serves="key_held", effect="carrying_key"),
                    StructuralAction("toggle_door", 5, "front_is_locked_door & carrying_key", serves="door_open",
                                     effect="front_is_open_door")])


@pytest.mark.expensive
def test_the_doorkey_mistake_is_flagged_dead_on_the_real_env():
    """door_open written as the toggle's precondition: SE never opens the door (0 % success), and check-bn says why."""
    pytest.importorskip("minigrid")
    import gymnasium as gym
    import minigrid  # noqa: F401

    def make():
        return gym.make("MiniGrid-DoorKey-5x5-v0", max_steps=120)

    wrong = check_bn(make, doorkey_bn("front_is_locked_door & carrying_key"), episodes=15, seed=0)
    assert wrong.dead == ("toggle_door",) and wrong.exit_code == 1
    assert by_name(wrong)["toggle_door"].se_served_held == by_name(wrong)["toggle_door"].se_rule_held > 0
    assert all(r.solved == 0 for r in wrong.runs if r.placement == "se")
    right = check_bn(make, doorkey_bn("front_is_open_door"), episodes=15, seed=0)
    assert not right.dead and by_name(right)["toggle_door"].se_fired > 0 and right.unsound == ()
