"""Wrong grounding on purpose: a BN whose predicates are misread with a given probability.

The paper's risk of "hallucinated" preconditions is a predicate read wrongly from the state (a
detector's false positive, a stale map). :class:`NoisyBN` measures what that costs: it is the same
BN, but every evaluation flips each predicate bit independently with probability ``flip_p``
before the subgoals, latches, rules and g* are derived from the flipped bits. Put it in any
placement (``Verifier(env, NoisyBN(bn, 0.05, seed=0))``) and wrap the raw env in an
:class:`~precondrl.placements.wrappers.Observer` with the true BN underneath to count the
structural actions that ran while their true rule was false (``benchmarks/minigrid/noisy_bn.py``).

Example:
    >>> import numpy as np
    >>> from precondrl import PreconditionBN, Predicate, State, StructuralAction
    >>> bn = PreconditionBN(n_actions=2, states=[State("x", lambda o: o[..., 0])],
    ...     predicates=[Predicate("near", ("x",), lambda x: x < 1.0)],
    ...     structural=[StructuralAction("grab", 1, "near")])
    >>> always = NoisyBN(bn, 1.0, seed=0)   # every bit flipped: "near" reads false where it holds
    >>> always.evaluate(np.array([0.5])).legal.tolist(), bn.evaluate(np.array([0.5])).legal.tolist()
    ([False], [True])
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from precondrl.core.bn import BatchEvaluation, Evaluation, PreconditionBN, SubgoalTracker
from precondrl.core.errors import BNValidationError

__all__ = ["NoisyBN"]


class NoisyBN(PreconditionBN):
    """``bn`` with each predicate bit flipped with probability ``flip_p`` at every evaluation.

    Args:
        bn: the true BN (its states and predicates are read, then the bits are flipped).
        flip_p: probability in [0, 1] of flipping each predicate bit, independently per bit and step.
        seed: seeds the flips; every ``reset(seed=s)`` of a placement wrapper re-seeds them from
            ``s`` (:meth:`reseed`), so an episode's flips depend only on its reset seed.

    Nothing is memoised across steps except the flip-free parts (the true predicates, and the
    rules given the flipped bits), and a wrapper built on a NoisyBN therefore evaluates every step.

    Raises:
        BNValidationError: ``flip_p`` outside [0, 1] or not a number, or ``bn`` not a PreconditionBN.
    """

    def __init__(self, bn: PreconditionBN, flip_p: float, seed: int | None = None) -> None:
        if not isinstance(bn, PreconditionBN):
            raise BNValidationError(f"NoisyBN wraps a PreconditionBN, got {type(bn).__name__}")
        try:
            p = float(flip_p)
        except (TypeError, ValueError):
            raise BNValidationError(f"NoisyBN flip_p must be a probability in [0, 1], got {flip_p!r}") from None
        if not (math.isfinite(p) and 0.0 <= p <= 1.0):
            raise BNValidationError(f"NoisyBN flip_p must be a probability in [0, 1], got {flip_p!r}")
        super().__init__(
            n_actions=bn.n_actions, states=bn.states, predicates=bn.predicates, subgoals=bn.subgoals,
            structural=bn.structural, navigation=bn.navigation, noop_action=bn.noop_action,
            action_names=bn.action_names, name=f"{bn.name}+flip{p:g}",
        )
        self.base = bn
        self.flip_p = p
        self._seed = seed
        self._rng = np.random.default_rng(seed)

    def reseed(self, seed: int | None) -> None:
        """Restart the flips from ``seed`` (placement wrappers call this at ``reset(seed=...)``)."""
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(3,)))

    def _flip(self, bits: np.ndarray) -> np.ndarray:
        if self.flip_p == 0.0:
            return bits
        return bits ^ (self._rng.random(bits.shape) < self.flip_p)

    def evaluate(self, obs: Any, *, env: Any = None, tracker: SubgoalTracker | None = None) -> Evaluation:
        """The true predicates of ``obs``, flipped, with subgoals, latches, rules and g* derived from them."""
        true = self.base.evaluate(obs, env=env)  # no tracker: the predicates only (memoised by the true BN)
        bits = self._flip(np.asarray(true.predicates, dtype=bool))
        ev, new_latched, new_key = self._from_predicates(tuple(bits.tolist()), None if tracker is None else tracker.latched)
        if tracker is not None:
            tracker.latched = new_latched  # type: ignore[assignment]  # read-only and shared, as in PreconditionBN
            tracker.key = new_key  # type: ignore[assignment]
        return ev

    def evaluate_batch(self, obs: Any, *, tracker: SubgoalTracker | None = None, n: int | None = None) -> BatchEvaluation:
        """Row by row through :meth:`evaluate` (a robustness tool: correctness over speed)."""
        size = n if n is not None else _batch_size(obs)
        rows = []
        for i in range(size):
            row_tracker = None
            if tracker is not None:
                row_tracker = self.new_tracker()
                row_tracker.latched = tracker.latched[i].copy()
                row_tracker.key = row_tracker.latched.tobytes()
            rows.append(self.evaluate(_row(obs, i), tracker=row_tracker))
            if tracker is not None and row_tracker is not None:
                tracker.latched[i] = row_tracker.latched
        return BatchEvaluation(
            np.stack([r.predicates for r in rows]), np.stack([r.subgoals for r in rows]), np.stack([r.legal for r in rows]),
            np.array([r.active_subgoal for r in rows]), np.stack([r.action_mask for r in rows]),
            np.stack([r.fireable for r in rows]))


def _row(obs: Any, i: int) -> Any:
    return {k: v[i] for k, v in obs.items()} if isinstance(obs, dict) else obs[i]


def _batch_size(obs: Any) -> int:
    first = next(iter(obs.values())) if isinstance(obs, dict) else obs
    return int(np.shape(first)[0])
