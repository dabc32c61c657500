"""How a :class:`~precondrl.core.bn.PreconditionBN` evaluates observations: :class:`Evaluator`.

Three paths, one definition. :meth:`Evaluator.evaluate_reference` follows the definitions
(states, predicates, subgoals in topological order, rules, g*, mask) and remembers nothing.
:meth:`Evaluator.evaluate` gives the same results from the BN's
:class:`~precondrl.core.memo.EvalCache`: with a ``memo_key`` a step costs the key and one
lookup; without one, the state reads and one lookup; the tables below are filled on misses
only. :meth:`Evaluator.evaluate_batch` evaluates a stack of observations with numpy, one
vectorised pass per node. Errors name the state or predicate that could not read the input.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from precondrl.core.errors import BNValidationError, ObservationError, ObservationLayoutError, PrecondError, describe
from precondrl.core.memo import EvalCache, Hit
from precondrl.core.nodes import BatchEvaluation, Evaluation, Predicate, State, StructuralAction, Subgoal, SubgoalTracker
from precondrl.core.rules import Bits, Rule
from precondrl.core.spec import is_int

if TYPE_CHECKING:
    from precondrl.core.bn import PreconditionBN

__all__ = ["Evaluator"]


def _frozen(bits: Sequence[bool]) -> np.ndarray:
    """``bits`` as a read-only bool array."""
    out = np.array(bits, dtype=bool)
    out.flags.writeable = False
    return out


def _bit_mask(bits: Iterable[bool]) -> int:
    """``bits`` packed into an int, bit i set iff ``bits[i]``: an exact key of the BN state."""
    return sum(1 << i for i, b in enumerate(bits) if b)


def _bad_state(vals: Sequence[Any]) -> int | None:
    """Index of the first state value that holds a NaN or an infinity or is complex, else None."""
    for i, v in enumerate(vals):
        if isinstance(v, np.ndarray | np.generic):
            kind = v.dtype.kind
            if kind == "c" or kind == "f" and not np.isfinite(v).all():
                return i
        elif isinstance(v, float) and not math.isfinite(v) or isinstance(v, complex):
            return i
    return None


class Evaluator:
    """The evaluation methods of :class:`~precondrl.core.bn.PreconditionBN` (its base class).

    Not built on its own: it reads the nodes, compiled rules and cache that the BN's constructor
    validates and builds (the attributes declared below).
    """

    name: str
    states: tuple[State, ...]
    predicates: tuple[Predicate, ...]
    subgoals: tuple[Subgoal, ...]
    structural: tuple[StructuralAction, ...]
    state_names: tuple[str, ...]
    predicate_names: tuple[str, ...]
    subgoal_names: tuple[str, ...]
    structural_ids: tuple[int, ...]
    subgoal_rules: tuple[Rule, ...]
    rules: tuple[Rule, ...]
    fire_rules: tuple[Rule | None, ...]
    _state_index: dict[str, int]
    _state_fns: tuple[Callable[[Any], Any], ...]
    _has_env_states: bool
    _pred_parent_idx: tuple[tuple[int, ...], ...]
    _pred_key: tuple[Callable[[Any], Any], ...]
    _bit_index: dict[str, int]
    _subgoal_order: tuple[int, ...]
    _compiled_subgoals: tuple[Callable[[Bits], bool], ...]
    _compiled_rules: tuple[Callable[[Bits], bool], ...]
    _compiled_fire: tuple[Callable[[Bits], bool] | None, ...]
    _latch: np.ndarray
    _struct_action: np.ndarray
    _base_mask: np.ndarray
    _cache: EvalCache | None
    _obs_key: Callable[[Any], Any] | None

    def _state_values(self, obs: Any, env: Any) -> list[Any]:
        if not self._has_env_states:
            return [f(obs) for f in self._state_fns]
        out = []
        for st in self.states:
            if st.source == "env":
                if env is None:
                    raise BNValidationError(
                        f"state {st.name!r} reads the env (source='env'); pass env= to evaluate()"
                    )
                out.append(st.fn(env.unwrapped))
            else:
                out.append(st.fn(obs))
        return out

    # error paths (never run on a valid observation)
    def _shapes(self, vals: Sequence[Any]) -> str:
        return ", ".join(f"{n}={np.shape(v) if isinstance(v, np.ndarray | np.generic) else type(v).__name__}"
                         for n, v in zip(self.state_names, vals, strict=False))

    def _state_error(self, obs: Any, env: Any, cause: Exception) -> ObservationLayoutError:
        """Name the state that could not read ``obs`` (states are cheap and pure: read them again one by one)."""
        name, source = "?", "obs"
        for st in self.states:
            try:
                st.fn(env.unwrapped if st.source == "env" else obs)
            except Exception as e:
                name, source, cause = st.name, st.source, e
                break
        if source == "env":
            return ObservationLayoutError(
                f"BN {self.name!r}: state {name!r} (source='env') could not read the env {describe(env)} "
                f"({type(cause).__name__}: {cause}); pass the env the state was written for as env=")
        return ObservationLayoutError(
            f"BN {self.name!r}: state {name!r} could not read the observation {describe(obs)} "
            f"({type(cause).__name__}: {cause}); pass observations with the layout the BN's states read")

    def _predicate_error(self, vals: Sequence[Any], cause: Exception, *, batch: bool) -> ObservationLayoutError:
        """Name the predicate that failed on these state values (predicates are pure: run them again)."""
        name, parents = "?", tuple(self.state_names)
        for pr, idx in zip(self.predicates, self._pred_parent_idx, strict=True):
            try:
                v = pr.fn(*[vals[i] for i in idx])
                if batch:
                    np.asarray(v, dtype=bool)
                else:
                    bool(v)
            except Exception as e:
                name, parents, cause = pr.name, pr.parents, e
                break
        got = ", ".join(f"{p}={describe(vals[self._state_index[p]], 60)}" for p in parents)
        fix = ("stack N observations along the first axis" if batch
               else "pass one observation (evaluate_batch takes a stack of them)")
        return ObservationLayoutError(
            f"BN {self.name!r}: predicate {name!r} failed on its state values {got} "
            f"({type(cause).__name__}: {cause}); {fix} with the layout the BN's states read")

    def _bad_state_error(self, i: int, value: Any, obs: Any) -> ObservationError:
        if np.iscomplexobj(value):
            return ObservationLayoutError(
                f"BN {self.name!r}: state {self.state_names[i]!r} is {describe(value, 60)}, a complex number, read from "
                f"the observation {describe(obs)}; states must be real: pass a real-valued observation")
        return ObservationError(
            f"BN {self.name!r}: state {self.state_names[i]!r} is {describe(value, 60)}, not finite, read from the "
            f"observation {describe(obs)}; the BN's predicates are not defined on NaN or infinite states: "
            "check the env's observation (or clip it) before the BN evaluates it")

    def evaluate(self, obs: Any, *, env: Any = None, tracker: SubgoalTracker | None = None) -> Evaluation:
        """Evaluate phi(s), sigma(s), rho(s) and g* for one observation.

        Predicates must be pure functions of their parent states: the result is memoised on the
        state values (and latches), so a step costs a few state reads and one dict lookup (with
        ``memo_key``, the key and one lookup). With ``cache=False`` this is :meth:`evaluate_reference`.

        Args:
            obs: one observation.
            env: the env, needed only by states with ``source="env"``.
            tracker: latched-subgoal memory; read and updated in place. Without it nothing latches.
        """
        key_fn = self._obs_key
        if key_fn is not None:  # the hot path: the key, one lookup, one count
            cache: EvalCache = self._cache  # type: ignore[assignment]  # set whenever key_fn is
            if tracker is None:
                table = cache.untracked
            else:  # the latches rarely change, and their keys are interned: usually the last table
                latch_key = tracker.key
                table = cache.last_table if latch_key is cache.last_latch_key else cache.observation_table(latch_key)
            try:  # free in Python >= 3.11 unless it raises: the hit path does no other check
                mk = key_fn(obs)
                hit = table.get(mk)
            except PrecondError:
                raise
            except Exception as e:  # an observation memo_key cannot read (wrong type, shape, dtype)
                raise self._memo_key_error(obs, e) from e
            if hit is None:
                hit = self._evaluate_states(obs, env, tracker)
                cache.remember_observation(table, mk, hit)
            else:
                cache.observation_hits += 1
        elif self._cache is not None:
            hit = self._evaluate_states(obs, env, tracker)
        else:
            return self.evaluate_reference(obs, env=env, tracker=tracker)
        if tracker is not None and hit[2] is not tracker.key:  # the same (interned) key: the latches held
            # cached latch arrays are read-only and shared: swap the reference, copy-on-write in reset()
            tracker.latched, tracker.key = hit[1], hit[2]  # type: ignore[assignment]  # set whenever tracker is
        return hit[0]

    def evaluate_reference(self, obs: Any, *, env: Any = None, tracker: SubgoalTracker | None = None) -> Evaluation:
        """:meth:`evaluate` by the definitions, remembering nothing (what ``cache=False`` runs).

        States, then predicates, then subgoals in topological order (a latched one stays true),
        then the rules rho, g* (the first unmet subgoal) and the action mask
        (:attr:`Evaluation.action_mask`: navigation, plus the env action of each legal rule).
        The memoised path must agree with it everywhere; the tests check that on real rollouts.
        Same arguments, errors and tracker update as :meth:`evaluate`.
        """
        vals = self._checked_states(obs, env)
        values: dict[str, bool] = {}
        try:
            for pr, idx in zip(self.predicates, self._pred_parent_idx, strict=True):
                values[pr.name] = bool(pr.fn(*[vals[i] for i in idx]))
        except PrecondError:
            raise
        except Exception as e:
            raise self._predicate_error(vals, e, batch=False) from e
        latched = None if tracker is None else tracker.latched
        for j in self._subgoal_order:
            held = latched is not None and self.subgoals[j].latch and bool(latched[j])
            values[self.subgoal_names[j]] = held or self.subgoal_rules[j].evaluate(values)
        legal = [rule.evaluate(values) for rule in self.rules]
        fireable = [ok and (f is None or f.evaluate(values)) for ok, f in zip(legal, self.fire_rules, strict=True)]
        pred = [values[n] for n in self.predicate_names]
        sub = [values[n] for n in self.subgoal_names]
        g_star = next((j for j, held in enumerate(sub) if not held), len(sub))
        ev = Evaluation(_frozen(pred), _frozen(sub), _frozen(legal), g_star, _bit_mask(pred + sub), cast("PreconditionBN", self),
                        _frozen(fireable))
        if tracker is not None:
            tracker.latched = tracker.latched | (ev.subgoals & self._latch)
            tracker.key = tracker.latched.tobytes()
        return ev

    def _checked_states(self, obs: Any, env: Any) -> list[Any]:
        """The state values of ``obs``, checked finite and real (errors name the state)."""
        try:
            vals = self._state_values(obs, env)
        except PrecondError:
            raise
        except Exception as e:
            raise self._state_error(obs, env, e) from e
        bad = _bad_state(vals)
        if bad is not None:
            raise self._bad_state_error(bad, vals[bad], obs)
        return vals

    def _evaluate_states(self, obs: Any, env: Any, tracker: SubgoalTracker | None) -> Hit:
        """Read the states and return the (memoised) evaluation with the tracker's next latches."""
        try:  # free unless it raises
            vals = [f(obs) for f in self._state_fns] if not self._has_env_states else self._state_values(obs, env)
        except PrecondError:
            raise
        except Exception as e:
            raise self._state_error(obs, env, e) from e
        cache: EvalCache = self._cache  # type: ignore[assignment]  # only called with a cache
        try:
            try:  # the hot path: numpy states (arrays and scalars) keyed by dtype, shape and bytes (the bytes
                # alone collide: complex64 0j and float64 0.0, int64 1 and float64 5e-324, shapes (2,) and (1, 2))
                parts: list[Any] = [(v.dtype, v.shape, v.tobytes()) for v in vals]
            except AttributeError:
                parts = [(v.dtype, v.shape, v.tobytes()) if isinstance(v, np.ndarray | np.generic) else (type(v), v)
                         for v in vals]
            parts.append(None if tracker is None else tracker.key)
            full_key = tuple(parts)
            key: tuple[Any, ...] | None = full_key
            hit = cache.states.get(full_key)
        except TypeError:  # unhashable state values: evaluate without memoisation
            key, hit = None, None
        if hit is not None:
            cache.states_hits += 1
            return hit
        cache.states_misses += 1
        # a new state: check its values once (a NaN state is never memoised, so it always gets here)
        bad = _bad_state(vals)
        if bad is not None:
            raise self._bad_state_error(bad, vals[bad], obs)
        hit = self._from_predicates(self._predicate_bits(vals, None if key is None else parts),
                                    None if tracker is None else tracker.latched)
        return hit if key is None else cache.store(cache.states, key, hit)

    def _predicate_bits(self, vals: list[Any], parts: list[Any] | None) -> tuple[bool, ...]:
        """phi(s) from the state values; memoised per predicate on its parents' ``parts`` (hashable) if given."""
        try:  # free unless a predicate raises (state values of the wrong shape or dtype)
            if parts is None:
                return tuple(bool(pr.fn(*[vals[i] for i in idx]))
                             for pr, idx in zip(self.predicates, self._pred_parent_idx, strict=True))
            cache: EvalCache = self._cache  # type: ignore[assignment]  # parts are given only with a cache
            state_key = tuple(parts[:len(self.states)])  # parts may end with the tracker's key
            hit = cache.predicate_bits.get(state_key)
            if hit is not None:
                cache.predicate_bits_hits += 1
                return hit
            cache.predicate_bits_misses += 1
            out = []
            for pr, idx, get_key, memo in zip(self.predicates, self._pred_parent_idx, self._pred_key, cache.predicate,
                                              strict=True):
                k = get_key(parts)
                b = memo.get(k)
                if b is None:
                    cache.predicate_misses += 1
                    b = cache.store(memo, k, bool(pr.fn(*[vals[i] for i in idx])))
                else:
                    cache.predicate_hits += 1
                out.append(b)
        except PrecondError:
            raise
        except Exception as e:
            raise self._predicate_error(vals, e, batch=False) from e
        return cache.store(cache.predicate_bits, state_key, tuple(out))

    def _from_predicates(self, pbits: tuple[bool, ...], latched: np.ndarray | None) -> Hit:
        """The evaluation (subgoals, rho, g*) and the next latches from predicate bits and latches.

        Memoised on (bits, latches), a handful of distinct keys: states with the same predicate
        values share one :class:`Evaluation`.
        """
        cache = self._cache
        if cache is None:
            return self._derive(pbits, latched)
        key = (pbits, None if latched is None else latched.tobytes())
        hit = cache.bits.get(key)
        if hit is None:
            cache.bits_misses += 1
            return cache.store(cache.bits, key, self._derive(pbits, latched))
        cache.bits_hits += 1
        return hit

    def _derive(self, pbits: tuple[bool, ...], latched: np.ndarray | None) -> Hit:
        """Subgoals (latched), rho, fireable and g* from the predicate bits, with the next latches."""
        lat = None if latched is None else latched.tolist()
        k = len(pbits)
        bits = list(pbits) + [False] * len(self.subgoals)
        for j in self._subgoal_order:
            v = self._compiled_subgoals[j](bits)
            if lat is not None and self._latch[j] and lat[j]:
                v = True
            bits[k + j] = v
        legal = [f(bits) for f in self._compiled_rules]
        fire = [ok and (f is None or f(bits)) for ok, f in zip(legal, self._compiled_fire, strict=True)]
        sub = _frozen(bits[k:])
        unmet = np.flatnonzero(~sub)
        g = int(unmet[0]) if unmet.size else len(self.subgoals)
        ev = Evaluation(_frozen(pbits), sub, _frozen(legal), g, _bit_mask(bits), cast("PreconditionBN", self),
                        _frozen(fire))
        if latched is None:
            return ev, None, None
        new_latched = latched | (sub & self._latch)
        new_latched.flags.writeable = False
        return ev, new_latched, new_latched.tobytes() if self._cache is None else self._cache.latch_key(new_latched)

    def _memo_key_error(self, obs: Any, cause: Exception) -> ObservationLayoutError:
        return ObservationLayoutError(
            f"BN {self.name!r}: memo_key could not read the observation {describe(obs)} "
            f"({type(cause).__name__}: {cause}); pass one observation with the layout the BN's states read")

    def evaluate_batch(
        self, obs: Any, *, tracker: SubgoalTracker | None = None, n: int | None = None
    ) -> BatchEvaluation:
        """Evaluate N stacked observations at once (vector envs); no Python loop over envs per rule.

        Args:
            obs: a batch (array or dict of arrays with a leading axis N).
            tracker: a ``SubgoalTracker(m, N)``, read and updated in place.
            n: batch size, when it cannot be read off ``obs``.
        """
        if any(st.source == "env" for st in self.states):
            raise BNValidationError("evaluate_batch cannot read env states (source='env'); evaluate one env at a time")
        vals = self._checked_states(obs, None)
        try:
            cols = [
                np.asarray(pr.fn(*[vals[i] for i in idx]), dtype=bool)
                for pr, idx in zip(self.predicates, self._pred_parent_idx, strict=True)
            ]
        except PrecondError:
            raise
        except Exception as e:
            raise self._predicate_error(vals, e, batch=True) from e
        if n is None:
            n = int(np.shape(cols[0])[0]) if cols and np.ndim(cols[0]) else 1
        elif not is_int(n) or n < 0:
            raise ObservationLayoutError(f"evaluate_batch: n must be the batch size (an int >= 0), got {describe(n)}")
        k, m = len(self.predicates), len(self.subgoals)
        bits = np.zeros((n, k + m), dtype=bool)
        for j, c in enumerate(cols):
            try:
                bits[:, j] = np.broadcast_to(c.reshape(-1) if c.ndim else c, (n,))
            except ValueError:
                raise ObservationLayoutError(
                    f"evaluate_batch: predicate {self.predicate_names[j]!r} gave shape {c.shape} for a batch of {n} "
                    f"observations (states: {self._shapes(vals)}); stack N observations along the first axis "
                    "and write states with obs[..., i] indexing") from None
        latched = tracker.latched if tracker is not None else None
        if latched is not None and np.shape(latched) != (n, m):
            raise ObservationLayoutError(
                f"evaluate_batch: the tracker holds latches of shape {np.shape(latched)} but the batch has {n} "
                f"observations and the BN {m} subgoals; use bn.new_tracker({n})")
        for j in self._subgoal_order:
            v = self.subgoal_rules[j].evaluate_batch(bits, self._bit_index)
            if latched is not None and self._latch[j]:
                v = v | latched[:, j]
            bits[:, k + j] = v
        legal = np.stack([r.evaluate_batch(bits, self._bit_index) for r in self.rules], axis=1)
        fire = legal.copy()
        for i, r in enumerate(self.fire_rules):
            if r is not None:
                fire[:, i] &= r.evaluate_batch(bits, self._bit_index)
        sub = bits[:, k:]
        if tracker is not None:
            np.logical_or(tracker.latched, sub & self._latch, out=tracker.latched)
        unmet = ~sub
        g = np.where(unmet.any(axis=1), unmet.argmax(axis=1), m) if m else np.zeros(n, dtype=np.int64)
        mask = np.tile(self._base_mask, (n, 1))
        for a in self.structural_ids:
            mask[:, a] = legal[:, self._struct_action == a].any(axis=1)
        return BatchEvaluation(bits[:, :k], sub, legal, g, mask, fire)

    def mask_for_key(self, key: int, legal: np.ndarray) -> np.ndarray:
        """The action mask of the BN state ``key`` (an :attr:`Evaluation.key`) whose rules gave ``legal``.

        Read-only; remembered per key in the cache's ``mask`` table.
        """
        cache = self._cache
        if cache is None:
            return self._mask_of(legal)
        hit = cache.mask.get(key)
        if hit is None:
            cache.mask_misses += 1
            return cache.store(cache.mask, key, self._mask_of(legal))
        cache.mask_hits += 1
        return hit

    def _mask_of(self, legal: Sequence[bool] | np.ndarray) -> np.ndarray:
        """Navigation, plus the env action of every legal structural rule (read-only)."""
        mask = self._base_mask.copy()
        for i, ok in enumerate(legal):
            if ok:
                mask[self._struct_action[i]] = True
        mask.flags.writeable = False
        return mask

    def action_mask(self, obs: Any, *, env: Any = None, tracker: SubgoalTracker | None = None) -> np.ndarray:
        """Legality over the full action space (navigation always legal, inert never)."""
        return self.evaluate(obs, env=env, tracker=tracker).action_mask

