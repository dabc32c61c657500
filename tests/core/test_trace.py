import dataclasses

import pytest
from toys import KeyDoorLine, key_door_bn

from precondrl.core.trace import TraceEvent
from precondrl.placements.wrappers import Enforcer


def test_fast_event_construction_equals_the_dataclass_init_and_stays_frozen():
    fields = {"step": 3, "episode": 1, "placement": "se", "kind": "autofired", "policy_action": 1,
              "executed_action": 3, "structural": ("pickup_key",), "legal": True, "rules": {"pickup_key": "at_key"},
              "values": {"at_key": True}, "active_subgoal": "has_key", "blocked": (), "reset_seed": 7}
    fast = TraceEvent._from_fields(fields)
    assert fast == TraceEvent(**fields) and fast.to_dict() == TraceEvent(**fields).to_dict()
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.step = 4  # type: ignore[misc]


def test_wrapper_events_carry_every_field():
    env = Enforcer(KeyDoorLine(), key_door_bn())
    env.reset(seed=0)
    events = []
    for _ in range(12):
        _, _, term, trunc, info = env.step(1)
        if info["precond"]["event"] is not None:
            events.append(info["precond"]["event"])
        if term or trunc:
            break
    assert events
    for event in events:
        assert set(vars(event)) == {f.name for f in dataclasses.fields(TraceEvent)}
