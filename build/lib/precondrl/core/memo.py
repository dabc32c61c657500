"""The memo tables of a :class:`~precondrl.core.bn.PreconditionBN`, owned by one :class:`EvalCache`.

A deterministic BN's evaluation is a pure function of the observation (and of the latches), so
:meth:`PreconditionBN.evaluate` remembers what it computed, in these tables (:data:`TABLES`):

* ``observation``: ``memo_key(obs)`` -> evaluation and next latches, one table per latch state
  (only for BNs built with ``memo_key``); a step that hits here reads no state;
* ``states``: the state values' bytes and the latches -> evaluation and next latches;
* ``predicate_bits``: the state values' bytes -> the predicate bits;
* ``predicate``: one table per predicate, its parents' bytes -> its bit;
* ``bits``: the predicate bits and the latches -> evaluation and next latches (rules, g*);
* ``mask``: :attr:`Evaluation.key` -> the action mask over the env's action space.

Every key is the value itself (bytes, tuples of bools, the evaluation's bit mask), never a hash
of it, so two different inputs never share an entry (a state's bytes stand for its value: each
state function returns one dtype and shape). Each table holds at most ``size`` entries; past
that, new inputs are evaluated without being remembered.

The tables are plain dicts and the counts plain int attributes (``<table>_hits``,
``<table>_misses``), updated by the BN itself: a hit on the hot path costs one lookup and one
integer addition. The latch keys the cache hands out are interned (one bytes object per latch
state), so the hot path finds the ``observation`` table of the tracker's latches by identity
with the last one looked up, almost always, instead of by a second lookup.

Example:
    >>> cache = EvalCache(n_predicates=2, size=4)
    >>> cache.stats()["states"]
    {'hits': 0, 'misses': 0, 'entries': 0}
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, TypeAlias, TypeVar

import numpy as np

if TYPE_CHECKING:
    from precondrl.core.bn import Evaluation

__all__ = ["DEFAULT_SIZE", "TABLES", "EvalCache", "Hit"]

DEFAULT_SIZE = 65536
"""Default number of entries each table keeps."""

TABLES = ("observation", "states", "predicate_bits", "predicate", "bits", "mask")
"""The table names :meth:`EvalCache.stats` reports, from the first looked up to the last."""

Hit: TypeAlias = tuple["Evaluation", "np.ndarray | None", "bytes | None"]
"""What the evaluation tables remember: the evaluation, the tracker's next latches and their key
(both None without a tracker)."""

V = TypeVar("V")

_NO_LATCH_KEY = object()  # matches no tracker key (nor None), so the first lookup fills the last-table slot


class EvalCache:
    """The memo tables of one BN (see the module docstring), with one size limit.

    Args:
        n_predicates: how many predicates the BN has (one ``predicate`` table each).
        size: the most entries any one table keeps (the ``observation`` tables together, and
            each predicate's table on its own).

    Raises:
        ValueError: ``size`` is not a positive int.
    """

    __slots__ = ("size", "observation", "untracked", "observation_entries", "last_latch_key", "last_table", "latch_keys",
                 "states", "predicate_bits", "predicate", "bits", "mask",
                 "observation_hits", "observation_misses", "states_hits", "states_misses", "predicate_bits_hits",
                 "predicate_bits_misses", "predicate_hits", "predicate_misses", "bits_hits", "bits_misses",
                 "mask_hits", "mask_misses")

    observation_hits: int
    observation_misses: int
    states_hits: int
    states_misses: int
    predicate_bits_hits: int
    predicate_bits_misses: int
    predicate_hits: int
    predicate_misses: int
    bits_hits: int
    bits_misses: int
    mask_hits: int
    mask_misses: int

    def __init__(self, n_predicates: int, size: int = DEFAULT_SIZE) -> None:
        if not isinstance(size, int | np.integer) or isinstance(size, bool) or size < 1:
            raise ValueError(f"the cache size must be a positive int (entries per table), got {size!r}")
        self.size = int(size)
        # latch key (tracker.key; None: no tracker) -> memo_key(obs) -> hit
        self.untracked: dict[Any, Hit] = {}
        self.observation: dict[bytes | None, dict[Any, Hit]] = {None: self.untracked}
        self.observation_entries = 0  # over every latch table
        self.last_latch_key: object = _NO_LATCH_KEY  # the latch key of the last observation table looked up
        self.last_table = self.untracked
        self.states: dict[tuple[Any, ...], Hit] = {}
        self.predicate_bits: dict[tuple[Any, ...], tuple[bool, ...]] = {}
        self.predicate: tuple[dict[Any, bool], ...] = tuple({} for _ in range(n_predicates))
        self.bits: dict[tuple[tuple[bool, ...], bytes | None], Hit] = {}
        self.mask: dict[int, np.ndarray] = {}
        self.latch_keys: dict[bytes, bytes] = {}  # one bytes object per latch state (see latch_key)
        self._reset()

    def _reset(self) -> None:
        """Zero every count."""
        for name in TABLES:
            setattr(self, f"{name}_hits", 0)
            setattr(self, f"{name}_misses", 0)

    def observation_table(self, latch_key: bytes | None) -> dict[Any, Hit]:
        """The ``observation`` table of one latch state (created on first use), remembered as the last one.

        The BN's hot path compares the tracker's key with ``last_latch_key`` by identity and
        calls this only when they differ (latch keys are interned: :meth:`latch_key`).
        """
        table = self.observation.get(latch_key)
        if table is None:
            table = self.observation[latch_key] = {}
        self.last_latch_key, self.last_table = latch_key, table
        return table

    def latch_key(self, latched: np.ndarray) -> bytes:
        """The key of the latches ``latched``: their bytes, one object per distinct value."""
        key = latched.tobytes()
        return self.latch_keys.setdefault(key, key) if len(self.latch_keys) < self.size else key

    def remember_observation(self, table: dict[Any, Hit], key: Any, hit: Hit) -> None:
        """Count a miss of an ``observation`` table and keep ``hit`` under ``key`` while there is room."""
        self.observation_misses += 1
        if self.observation_entries < self.size:
            table[key] = hit
            self.observation_entries += 1

    def store(self, table: dict[Any, V], key: Any, value: V) -> V:
        """Keep ``value`` under ``key`` in ``table`` while it has room; return ``value``."""
        if len(table) < self.size:
            table[key] = value
        return value

    def clear(self) -> None:
        """Forget every entry and reset the counts (the next evaluations recompute and refill).

        The tables are emptied in place (the BN's hot path holds references to some of them).
        """
        tables: tuple[dict[Any, Any], ...] = (*self.observation.values(), self.states, self.predicate_bits,
                                              *self.predicate, self.bits, self.mask)
        for table in tables:
            table.clear()
        self.observation_entries = 0
        self._reset()

    def stats(self) -> dict[str, dict[str, int]]:
        """Hits, misses and entries per table name (:data:`TABLES`; latch and predicate tables summed).

        Example:
            >>> cache = EvalCache(n_predicates=1)
            >>> cache.bits_misses += 1
            >>> cache.store(cache.bits, ((True,), None), None) is None
            True
            >>> cache.stats()["bits"]
            {'hits': 0, 'misses': 1, 'entries': 1}
        """
        entries = {"observation": self.observation_entries, "states": len(self.states),
                   "predicate_bits": len(self.predicate_bits), "predicate": sum(len(t) for t in self.predicate),
                   "bits": len(self.bits), "mask": len(self.mask)}
        return {name: {"hits": getattr(self, f"{name}_hits"), "misses": getattr(self, f"{name}_misses"),
                       "entries": entries[name]} for name in TABLES}
