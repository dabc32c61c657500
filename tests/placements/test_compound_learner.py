"""SL's label memory on compound actions: rare labels kept and sampled evenly."""

from __future__ import annotations

import numpy as np
import pytest

from precondrl.placements.compound_learner import LabelMemory


def test_balanced_memory_keeps_a_rare_label_that_a_single_ring_evicts():
    x = np.zeros(3, np.float32)
    rings = {b: LabelMemory(100, 3, 2, balanced=b) for b in (True, False)}
    for m in rings.values():
        m.add(x, 1)
        for _ in range(1000):
            m.add(x, 0)
    rng = np.random.default_rng(0)
    assert rings[True].sample(64, rng)[1].sum() == 32  # half of every batch, 1,000 steps later
    assert rings[False].sample(64, rng)[1].sum() == 0  # evicted


def test_single_ring_samples_uniformly_as_one_fifo():
    m = LabelMemory(10, 1, 3, balanced=False)
    for k in range(15):
        m.add(np.full(1, k, np.float32), k % 3)
    xb, _ = m.sample(1000, np.random.default_rng(0))
    assert set(xb[:, 0].astype(int)) == set(range(5, 15))  # the last 10 pairs


def test_memory_state_round_trips_and_refuses_another_shape():
    m = LabelMemory(6, 2, 3, balanced=True)
    for k in range(7):
        m.add(np.full(2, k, np.float32), k % 3)
    copy = LabelMemory(6, 2, 3, balanced=True)
    copy.load_state_dict(m.state_dict())
    np.testing.assert_array_equal(copy.x, m.x)
    np.testing.assert_array_equal(copy.n, m.n)
    with pytest.raises(ValueError, match="does not fit this learner"):
        LabelMemory(6, 2, 2, balanced=True).load_state_dict(m.state_dict())
