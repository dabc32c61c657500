"""Fetch reference rows on the real env: the proportional controller, and SL at evaluation never reading rho."""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np
import pytest

pytest.importorskip("gymnasium_robotics")
torch = pytest.importorskip("torch")

from precondrl.core.bn import PreconditionBN  # noqa: E402
from precondrl.core.errors import ObservationLayoutError, PrecondError  # noqa: E402
from precondrl.domains.fetch import (  # noqa: E402
    SUCCESS_2CM,
    ProportionalController,
    ScriptedPickPlace,
    cube_goal_distance,
    make_bn,
    make_env,
)
from precondrl.experiments.references import FETCH_REFERENCE, evaluate_p_controller, write_results  # noqa: E402
from precondrl.experiments.runs import EVAL_SEED  # noqa: E402
from precondrl.experiments.tables import collect_rows  # noqa: E402

EPISODES = 30


def _rate(placement: str) -> tuple[float, float]:
    """The controller's (is_success rate, 2 cm rate) on the first EPISODES evaluation episodes."""
    env = make_env(placement)
    ctl = ProportionalController()
    wins, two = [], []
    for k in range(EPISODES):
        obs, _ = env.reset(seed=EVAL_SEED + k)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(ctl(obs))
            done = term or trunc
        wins.append(bool(info["is_success"]))
        two.append(cube_goal_distance(env) < SUCCESS_2CM)
    env.close()
    return float(np.mean(wins)), float(np.mean(two))


@pytest.mark.expensive
def test_the_proportional_controller_solves_se_targets_and_not_se():
    on_targets, _ = _rate("se_targets")
    on_se, on_se_2cm = _rate("se")
    assert on_targets >= 0.9  # what se_targets' goal dict gives with no learning
    assert on_se <= 0.2 and on_se_2cm <= on_se + 1e-12  # the paper's SE: the env's goal and the cube


def test_the_controller_is_the_issues_formula_and_names_a_bad_input():
    ctl = ProportionalController()
    obs = {"desired_goal": np.array([1.0, 0.5, 0.42]), "achieved_goal": np.array([1.0, 0.55, 0.5])}
    np.testing.assert_allclose(ctl(obs), np.clip(10 * (obs["desired_goal"] - obs["achieved_goal"]), -1, 1), rtol=1e-6)
    assert ctl(obs).dtype == np.float32 and ctl(obs).shape == (3,)
    with pytest.raises(ObservationLayoutError, match="achieved_goal"):
        ctl({"desired_goal": np.zeros(3)})
    with pytest.raises(ObservationLayoutError, match=r"\(4,\)"):
        ctl({"desired_goal": np.zeros(4), "achieved_goal": np.zeros(3)})
    with pytest.raises(ValueError, match="-1"):
        ProportionalController(gain=-1)


@pytest.mark.expensive
def test_the_reference_row_is_written_as_an_evaluation_and_read_by_the_table(tmp_path):
    a = evaluate_p_controller(episodes=4, seed=0)
    b = evaluate_p_controller(episodes=4, seed=1)
    assert a["eval_seed"] == EVAL_SEED and b["eval_seed"] == EVAL_SEED + 4  # seed 1: the next block of episodes
    assert a["success_2cm"] == np.mean(np.array(a["final_distance"]) < SUCCESS_2CM)
    assert a["success_2cm"] <= a["success_rate"] + 1e-12  # within 2 cm implies within 5 cm
    assert evaluate_p_controller(episodes=4, seed=0)["final_distance"] == a["final_distance"]  # deterministic
    write_results(tmp_path, "fetch-pick-place", FETCH_REFERENCE, [a, b], command="test")
    saved = json.loads((tmp_path / "fetch-pick-place" / f"{FETCH_REFERENCE}-s1" / f"eval_{FETCH_REFERENCE}.json").read_text())
    assert saved["command"] == "test" and saved["reference"] and saved["env_steps"] == 0
    (row,) = collect_rows("fetch-pick-place", tmp_path, reps=50)
    assert row["method"] == FETCH_REFERENCE and row["setting"] == "reference" and row["placement"] is None
    assert row["seeds"] == [0, 1] and row["success_2cm"] == pytest.approx((a["success_2cm"] + b["success_2cm"]) / 2)
    with pytest.raises(PrecondError, match="episodes"):
        evaluate_p_controller(episodes=0)
    with pytest.raises(PrecondError, match="3-D motion"):
        evaluate_p_controller(episodes=1, placement="baseline")


# ---------------------------------------------------------------------- SL never reads rho at evaluation


def _negated(bn: PreconditionBN) -> PreconditionBN:
    """The same BN with every structural rule rho replaced by its negation."""
    structural = [dataclasses.replace(sa, rule=f"~({bn.rule_text(i)})") for i, sa in enumerate(bn.structural)]
    return PreconditionBN(n_actions=bn.n_actions, states=bn.states, predicates=bn.predicates, subgoals=bn.subgoals,
                          structural=structural, navigation=bn.navigation, action_names=bn.action_names,
                          name=f"{bn.name}-negated")


def _fitted_head(bn: PreconditionBN) -> torch.nn.Module:
    """P_psi fitted on every (phi, sigma) bit pattern to the slot gate's phase, so it fires.

    Close (1) where the rule holds or the fingers are closing at the cube (the gate's window, read
    from the state), hold (2) while holding, idle (0) elsewhere.
    """
    from precondrl.placements.learner import make_p_head

    names = bn.predicate_names + bn.subgoal_names
    x = np.array(list(itertools.product([0.0, 1.0], repeat=len(names))), dtype=np.float32)
    v = {n: x[:, i].astype(bool) for i, n in enumerate(names)}
    close = v["reached"] & ~v["holding"]  # the rule (fingers open) or the window (fingers closing)
    y = np.where(v["holding"], 2, np.where(close, 1, 0))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny net: one thread is faster on a shared machine
    try:
        torch.manual_seed(0)
        head = make_p_head(bn.feature_dim, 2)
        opt = torch.optim.Adam(head.parameters(), lr=3e-2)
        xt, yt = torch.from_numpy(x), torch.from_numpy(y.astype(np.int64))
        for _ in range(300):
            loss = torch.nn.functional.cross_entropy(head(xt), yt)
            opt.zero_grad()
            loss.backward()
            opt.step()
    finally:
        torch.set_num_threads(threads)
    assert bool((head(xt).argmax(-1) == yt).all())
    return head


def _executed(env, seeds):
    """Per episode: the full actions sent to the raw env and the BN's legality of GRASP before each step."""
    ctl = ScriptedPickPlace(navigation_only=True)  # reads predicates and subgoals only, never rho
    out = []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        ctl.reset(s)
        acts, legal, done = [], [], False
        while not done:
            legal.append(bool(env.get_wrapper_attr("evaluation").legal[0]))
            obs, _, term, trunc, info = env.step(ctl(obs, env))
            acts.append(np.asarray(info["precond"]["executed_action"]).copy())
            done = term or trunc
        out.append((np.array(acts), legal))
    return out


def test_sl_at_evaluation_takes_the_same_actions_when_every_rule_is_negated():
    bn = make_bn()
    neg = _negated(bn)
    assert neg.rule_text(0) != bn.rule_text(0)
    head = _fitted_head(bn)
    seeds = [EVAL_SEED + k for k in range(2)]
    plain = _executed(make_env("sl", sl_head=head, sl_training=False), seeds)
    flipped = _executed(make_env("sl", sl_head=head, sl_training=False, bn=neg), seeds)
    for (a, legal_a), (b, legal_b) in zip(plain, flipped, strict=True):
        np.testing.assert_array_equal(a, b)  # the gripper values (and motions) actually sent are identical
        assert legal_a == [not x for x in legal_b]  # the BN really was swapped: rho is negated at every step
    assert all((a[:, 3] < 0).any() for a, _ in plain)  # P_psi did close the gripper in every episode


def test_sl_whose_head_agrees_with_the_gate_executes_what_se_executes():
    """With phases, a head that agrees with the slot gate sends SE's actions: closes where SE closes,
    stands still while closing and moves again once holding (so SL differs from SE only where P_psi errs)."""
    head = _fitted_head(make_bn())
    seeds = [EVAL_SEED + k for k in range(2)]
    se = _executed(make_env("se"), seeds)
    sl = _executed(make_env("sl", sl_head=head, sl_training=False), seeds)
    for (a, _), (b, _) in zip(se, sl, strict=True):
        np.testing.assert_array_equal(a, b)
        closed = b[:, 3] < 0
        assert (closed & (b[:, :3] == 0).all(1)).any()  # still while the fingers close
        assert (closed & (b[:, :3] != 0).any(1)).any()  # carried, the gripper closed, once holding


def test_sl_refuses_a_head_of_the_wrong_width():
    from precondrl.core.errors import BNValidationError
    from precondrl.placements.learner import make_p_head

    with pytest.raises(BNValidationError, match="outputs 2 logits; with phases=True it needs 3"):
        make_env("sl", sl_head=make_p_head(make_bn().feature_dim, 1), sl_training=False)
