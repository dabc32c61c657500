"""The precondition BN of the taxi-routing task (paper Figure 4c, after Q-Cogni).

States (read from the :class:`~precondrl.domains.astoria.env.TaxiRoutingEnv` observation):
* ``dest`` = ``obs[..., 2]``, ``taxi_pos`` = ``obs[..., 0]``, ``pax_pos`` = ``obs[..., 1]`` (node indices);
* ``pax_status`` = ``obs[..., 3:5]`` (in-taxi flag, delivered flag).

Predicates:
* ``taxi_at_dest``: taxi_pos == dest;  ``taxi_at_pax``: taxi_pos == pax_pos;
* ``pax_aboard``: the in-taxi flag;  ``pax_delivered``: the delivered flag (the observed effect of dropoff).

Subgoals (ordered):
1. ``pax_in_taxi`` = ``pax_aboard | pax_delivered`` (latched: the passenger was collected);
2. ``deliver`` = ``pax_in_taxi & taxi_at_dest & pax_delivered`` (the figure's parents
   taxi_at_dest and pax_in_taxi, plus the dropoff's observed effect).

Structural actions:
* ``pickup`` = ``taxi_at_pax & ~pax_in_taxi`` serves ``pax_in_taxi``;
* ``dropoff`` = ``taxi_at_dest & pax_in_taxi & ~deliver`` serves ``deliver`` (``~deliver`` keeps the
  rule sound: a second dropoff has no effect).

Navigation is the ``D`` move slots; ``wait`` (id ``D + 2``) is inert and is the ``noop_action``
that SV substitutes for a blocked pickup/dropoff. The rules agree exactly with the env's dynamics:
a structural action changes the state iff its rule holds. Declared effects: ``pickup`` ->
``pax_aboard``, ``dropoff`` -> ``pax_delivered & ~pax_aboard``; ``precondrl check-bn astoria-taxi``
checks both ways (sound and complete) on the real env, with the Dijkstra policy as the scripted one.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from precondrl.core.bn import PreconditionBN, Predicate, State, StructuralAction, Subgoal
from precondrl.domains.astoria.env import DELIVERED, DEST, IN_TAXI, PAX, TAXI

__all__ = ["make_bn", "target_node"]


def _slots(env_or_slots: Any) -> int:
    if isinstance(env_or_slots, int | np.integer) and not isinstance(env_or_slots, bool):
        d = int(env_or_slots)
    else:
        u = getattr(env_or_slots, "unwrapped", env_or_slots)
        found = getattr(u, "n_move_slots", None)
        if found is None:
            found = getattr(u, "max_degree", None)
        if found is None:
            raise TypeError(
                f"make_bn needs a TaxiRoutingEnv, a StreetNetwork or the number of move slots, got {type(env_or_slots).__name__}"
            )
        d = int(found)
    if d < 1:
        raise ValueError(f"the number of move slots must be >= 1, got {d}")
    return d


def make_bn(env_or_slots: Any = 5) -> PreconditionBN:
    """The taxi-routing precondition BN for ``D`` move slots (``n_actions = D + 3``).

    Args:
        env_or_slots: a :class:`TaxiRoutingEnv` (wrapped or not), a :class:`StreetNetwork`
            (its max out-degree) or ``D`` itself. Default 5, the Astoria graph's max out-degree.
    """
    d = _slots(env_or_slots)
    pickup, dropoff, wait = d, d + 1, d + 2
    states = [
        State("dest", lambda o: o[..., DEST], doc="destination node index"),
        State("taxi_pos", lambda o: o[..., TAXI], doc="taxi node index"),
        State("pax_pos", lambda o: o[..., PAX], doc="passenger node index (the taxi's while aboard)"),
        State("pax_status", lambda o: o[..., IN_TAXI : DELIVERED + 1], doc="(in taxi, delivered) flags"),
    ]
    predicates = [
        Predicate("taxi_at_dest", ("taxi_pos", "dest"), lambda t, g: t == g, doc="the taxi is at the destination"),
        Predicate("taxi_at_pax", ("taxi_pos", "pax_pos"), lambda t, p: t == p, doc="the taxi is at the passenger"),
        Predicate("pax_aboard", ("pax_status",), lambda s: s[..., 0] > 0.5, doc="the passenger is in the taxi"),
        Predicate("pax_delivered", ("pax_status",), lambda s: s[..., 1] > 0.5, doc="the passenger was dropped at the destination"),
    ]
    subgoals = [
        Subgoal("pax_in_taxi", "pax_aboard | pax_delivered", latch=True, doc="the passenger was collected"),
        Subgoal("deliver", "pax_in_taxi & taxi_at_dest & pax_delivered", doc="the passenger was delivered"),
    ]
    structural = [
        StructuralAction("pickup", pickup, "taxi_at_pax & ~pax_in_taxi", serves="pax_in_taxi", effect="pax_aboard"),
        StructuralAction("dropoff", dropoff, "taxi_at_dest & pax_in_taxi & ~deliver", serves="deliver",
                         effect="pax_delivered & ~pax_aboard"),
    ]
    return PreconditionBN(
        name="astoria-taxi",
        n_actions=d + 3,
        states=states,
        predicates=predicates,
        subgoals=subgoals,
        structural=structural,
        navigation=tuple(range(d)),
        noop_action=wait,
        action_names=tuple(f"move_{k}" for k in range(d)) + ("pickup", "dropoff", "wait"),
    )


def target_node(obs: np.ndarray) -> np.ndarray:
    """g*'s node: the current leg's target index, the passenger before pickup, the destination after.

    Works on one observation (returns a 0-d int64 array) or a batch ``(N, 5)`` (returns ``(N,)``).
    """
    o = np.asarray(obs)
    after = (o[..., IN_TAXI] > 0.5) | (o[..., DELIVERED] > 0.5)
    return np.where(after, o[..., DEST], o[..., PAX]).astype(np.int64)
