"""NoisyBN: predicates misread with probability p, everything else derived from the flipped bits."""

import numpy as np
import pytest
from toys import KeyDoorLine, key_door_bn

from precondrl import BNValidationError, MemoryTracer, Observer, Verifier
from precondrl.core.noisy import NoisyBN


def _observations(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return [np.array([rng.integers(8) / 7, rng.integers(2), rng.integers(2)], dtype=np.float32) for _ in range(n)]


def test_flip_p_zero_is_the_true_bn_latches_included():
    bn = key_door_bn()
    noisy = NoisyBN(bn, 0.0, seed=1)
    t1, t2 = bn.new_tracker(), noisy.new_tracker()
    for obs in _observations():
        a, b = bn.evaluate(obs, tracker=t1), noisy.evaluate(obs, tracker=t2)
        assert a.values() == b.values() and np.array_equal(a.action_mask, b.action_mask)
        assert a.active_subgoal == b.active_subgoal and np.array_equal(t1.latched, t2.latched)


def test_each_bit_flips_at_the_given_rate_and_the_rules_follow_the_flipped_bits():
    bn = key_door_bn()
    noisy = NoisyBN(bn, 0.2, seed=0)
    obs = _observations(2000)
    flips = np.array([bn.evaluate(o).predicates ^ noisy.evaluate(o).predicates for o in obs])
    assert abs(flips.mean() - 0.2) < 0.02  # 8,000 bits: 5 standard deviations is 0.022
    ev = NoisyBN(bn, 1.0).evaluate(np.array([2 / 7, 0, 0], dtype=np.float32))  # at the key, no key: all flipped
    assert ev.values()["at_key"] is False and ev.values()["has_key"] is True and not ev.legal.any()


def test_same_seed_same_flips_and_reseed_restarts_them():
    bn = key_door_bn()
    obs = _observations(50)
    a, b = NoisyBN(bn, 0.3, seed=7), NoisyBN(bn, 0.3, seed=7)
    assert [a.evaluate(o).bits for o in obs] == [b.evaluate(o).bits for o in obs]
    a.reseed(11)
    first = [a.evaluate(o).bits for o in obs]
    a.reseed(11)
    assert [a.evaluate(o).bits for o in obs] == first


def test_batch_evaluation_is_the_row_by_row_evaluation():
    bn = key_door_bn()
    obs = np.stack(_observations(64))
    a, b = NoisyBN(bn, 0.25, seed=3), NoisyBN(bn, 0.25, seed=3)
    tracker = a.new_tracker(64)
    batch = a.evaluate_batch(obs, tracker=tracker)
    rows = [b.evaluate(o) for o in obs]
    assert np.array_equal(batch.legal, np.stack([r.legal for r in rows]))
    assert np.array_equal(batch.action_mask, np.stack([r.action_mask for r in rows]))
    assert np.array_equal(tracker.latched, batch.subgoals & np.array([True, True]))


@pytest.mark.parametrize("p", [-0.1, 1.5, float("nan"), "often", None])
def test_a_flip_probability_outside_zero_one_is_refused(p):
    with pytest.raises(BNValidationError, match="flip_p"):
        NoisyBN(key_door_bn(), p)


def test_under_noise_sv_fires_what_its_own_bn_allows_and_the_true_bn_sees_the_illegal_ones():
    bn = key_door_bn()
    truth, own = MemoryTracer(), MemoryTracer()
    env = Verifier(Observer(KeyDoorLine(), bn, tracer=truth), NoisyBN(bn, 0.3), tracer=own)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(400):
        _, _, term, trunc, _ = env.step(int(rng.integers(5)))
        if term or trunc:
            env.reset()
    assert own.counts()["illegal"] == 0  # SV's guarantee holds for the BN it is given
    assert truth.counts()["illegal"] > 0  # ... and the true BN shows what misreading it costs
