"""SL on a compound action: P_psi decides the structural slot from phi(s), sigma(s) (torch).

P_psi is a small MLP trained online by cross-entropy against the BN's slot gate (the decision SE
would execute); pi_theta supplies only the motion, so its action space is the motion and the slot
is part of the env's dynamics, exactly as under SE. At inference no mask is applied: the head's
argmax sets the slot and firings the gate would not allow are traced as ``illegal``.

With ``phases`` (the default) the head learns the gate's three outcomes: ``idle`` (open), ``close``
(the rule or the grasp window: the slot fires and, under ``SlotSpec.still``, the arm stands still)
and ``hold`` (the hold condition: the slot fires and the arm moves). A head that agrees with the
BN then executes what SE executes. Without ``phases`` it learns fire / no fire, and the arm stands
still for the first ``SlotSpec.window`` steps of each of its own firings.

With ``balanced`` (the default) the label memory keeps one ring per class and each gradient step
draws evenly from the classes seen: a rare label (a grasp starts in about 1 % of the steps early in
training) is neither outvoted in the loss nor evicted by the common one.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from precondrl.core.bn import PreconditionBN
from precondrl.core.errors import BNValidationError
from precondrl.core.trace import Tracer
from precondrl.placements.compound import CompoundEnforcer, SlotSpec
from precondrl.placements.learner import make_p_head

__all__ = ["CompoundLearner", "LabelMemory"]

IDLE, CLOSE, HOLD = 0, 1, 2
"""The head's classes with ``phases``; without, 0 = idle and 1 = fire."""
_PHASE = {"idle": IDLE, "rule": CLOSE, "window": CLOSE, "hold": HOLD}


class LabelMemory:
    """The learner's recent (features, label) pairs: one ring, or one ring per class (``balanced``).

    Args:
        size: pairs kept in all (split evenly between the classes when ``balanced``).
        dim: feature width.
        n_classes: number of labels.
        balanced: one ring per class, sampled evenly over the classes seen so far.

    Example:
        >>> m = LabelMemory(4, 1, 2, balanced=True)
        >>> for y in [0, 0, 0, 1, 0, 0]:
        ...     m.add(np.zeros(1, np.float32), y)
        >>> sorted(m.sample(4, np.random.default_rng(0))[1].tolist())
        [0, 0, 1, 1]
    """

    def __init__(self, size: int, dim: int, n_classes: int, *, balanced: bool) -> None:
        rings = n_classes if balanced else 1
        if size < rings:
            raise ValueError(f"LabelMemory: size {size} cannot hold one pair per ring ({rings}); pass size >= {rings}")
        self.balanced = balanced
        self.cap = size // rings
        self.x = np.zeros((rings, self.cap, dim), np.float32)
        self.y = np.zeros((rings, self.cap), np.int64)
        self.n = np.zeros(rings, np.int64)

    def add(self, x: np.ndarray, y: int) -> None:
        """Store one pair (over the oldest of its ring once full)."""
        r = y if self.balanced else 0
        i = self.n[r] % self.cap
        self.x[r, i], self.y[r, i] = x, y
        self.n[r] += 1

    def sample(self, batch: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``batch`` pairs drawn uniformly within each ring, the rings in equal shares (rings seen so far)."""
        rings = np.flatnonzero(self.n)
        share = np.full(len(rings), batch // len(rings))
        share[: batch - share.sum()] += 1
        idx = [(r, rng.integers(min(self.n[r], self.cap), size=k)) for r, k in zip(rings, share, strict=True)]
        return (np.concatenate([self.x[r, i] for r, i in idx]), np.concatenate([self.y[r, i] for r, i in idx]))

    def state_dict(self) -> dict[str, Any]:
        """The stored pairs and counts."""
        full = [min(int(n), self.cap) for n in self.n]
        return {"n": self.n.tolist(), "x": [self.x[r, :k].copy() for r, k in enumerate(full)],
                "y": [self.y[r, :k].copy() for r, k in enumerate(full)]}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output (or a one-ring state whose ``n`` is an int)."""
        n = np.atleast_1d(np.asarray(state["n"], np.int64))
        xs = state["x"] if isinstance(state["x"], list) else [state["x"]]
        ys = state["y"] if isinstance(state["y"], list) else [state["y"]]
        if len(n) != len(self.n) or any(np.asarray(x).shape[1:] != self.x.shape[2:] or len(x) > self.cap for x in xs):
            raise ValueError(f"label memory of {len(n)} ring(s), shapes {[np.asarray(x).shape for x in xs]}, does not "
                             f"fit this learner ({len(self.n)} ring(s) of {self.cap} x {self.x.shape[2]})")
        for r, (x, y) in enumerate(zip(xs, ys, strict=True)):
            self.x[r, : len(x)], self.y[r, : len(y)] = x, y
        self.n[:] = n


class CompoundLearner(CompoundEnforcer):
    """SL wrapper: the slot is set by a learned head; while ``training`` the head learns the BN labels.

    Args:
        env, bn, slot, tracer: as for :class:`~precondrl.placements.compound.CompoundEnforcer`.
        seed: seeds the head's initialisation and its sampling.
        train_every: env steps between two gradient steps of P_psi.
        batch: samples per gradient step (drawn from the label memory).
        memory: label pairs kept (see :class:`LabelMemory`).
        lr: Adam learning rate of P_psi.
        explore: while training, sample the slot from P_psi instead of taking its argmax.
        head: share an existing P_psi (e.g. the training env's, for an evaluation env).
        training: learn from the BN labels (False at inference: no labels, no mask).
        phases: learn the gate's idle / close / hold (the arm still while closing, as under SE);
            False: fire / no fire, the arm still for the first ``slot.window`` steps of a firing.
        balanced: one label ring per class, sampled evenly (False: one ring, sampled uniformly).

    Raises:
        BNValidationError: ``head`` does not output one logit per class (3 with ``phases``, else 2).
    """

    placement = "sl"

    def __init__(self, env: gym.Env[Any, Any], bn: PreconditionBN, slot: SlotSpec, *, tracer: Tracer | None = None,
                 seed: int = 0, train_every: int = 10, batch: int = 128, memory: int = 20_000, lr: float = 1e-3,
                 explore: bool = True, head: Any = None, training: bool = True, phases: bool = True,
                 balanced: bool = True) -> None:
        import torch

        gym.utils.RecordConstructorArgs.__init__(
            self, bn=bn, slot=slot, tracer=tracer, seed=seed, train_every=train_every, batch=batch, memory=memory,
            lr=lr, explore=explore, head=head, training=training, phases=phases, balanced=balanced,
            _disable_deepcopy=True)
        super().__init__(env, bn, slot, tracer=tracer)
        n_classes = 3 if phases else 2
        gen = torch.Generator().manual_seed(seed)
        if head is None:
            with torch.random.fork_rng():
                torch.manual_seed(seed)
                head = make_p_head(bn.feature_dim, n_classes - 1)  # logits over the classes
        with torch.no_grad():
            width = int(head(torch.zeros(1, bn.feature_dim)).shape[-1])
        if width != n_classes:
            raise BNValidationError(f"the SL head outputs {width} logits; with phases={phases} it needs {n_classes} "
                                    f"(make_p_head({bn.feature_dim}, {n_classes - 1}))")
        self.head = head
        self._opt = torch.optim.Adam(self.head.parameters(), lr=lr)
        self._gen = gen
        self.training, self.explore, self.phases = training, explore, phases
        self.train_every, self.batch = train_every, batch
        self.labels = LabelMemory(memory, bn.feature_dim, n_classes, balanced=balanced)
        self._rng = np.random.default_rng(seed)
        self._seed = seed
        self._still_left = 0
        self.losses: list[float] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset as :class:`CompoundObserver` does; a ``seed`` also reseeds P_psi's exploration draws."""
        if seed is not None:  # same reset seed, same episode (the head's weights aside)
            self._gen.manual_seed(int(np.random.SeedSequence([self._seed, seed]).generate_state(1)[0]))
        return super().reset(seed=seed, options=options)

    def to_env_action(self, action: Any, allowed: bool, reason: str) -> tuple[np.ndarray, str | None]:
        """The policy's motion with the slot set by the head P_psi (trained on the BN's label while ``training``)."""
        import torch

        motion = self._check(action, self._full_dim - 1)
        ev = self.evaluation
        with torch.no_grad():
            logits = self.head(torch.as_tensor(ev.features)[None])[0]
        if self.training and self.explore:
            c = int(torch.multinomial(torch.softmax(logits, -1), 1, generator=self._gen).item())
        else:
            c = int(logits.argmax().item())
        if self.training:
            self._learn(ev.features, _PHASE[reason] if self.phases else int(allowed))
        fire = c != IDLE
        starts = fire and not self._firing
        if self.phases:
            still = c == CLOSE
        else:  # the arm stands still for the first `window` steps of each of P_psi's own firings
            self._still_left = self.slot.window if starts else (self._still_left if fire else 0)
            still = self._still_left > 0
            self._still_left = max(0, self._still_left - 1)
        a = np.empty(self._full_dim, dtype=np.float32)
        a[self._keep] = 0.0 if self.slot.still and still else motion
        a[self.slot.index] = self.slot.fire_value if fire else self.slot.idle_value
        return a, ("fired" if allowed else "illegal") if starts else None

    def _learn(self, x: np.ndarray, y: int) -> None:
        import torch
        import torch.nn.functional as F

        self.labels.add(x, y)
        n = int(self.labels.n.sum())  # labels seen so far, one per training step
        if n % self.train_every or n < self.batch:
            return
        xb, yb = self.labels.sample(self.batch, self._rng)
        loss = F.cross_entropy(self.head(torch.from_numpy(xb)), torch.from_numpy(yb))
        self._opt.zero_grad()
        loss.backward()
        self._opt.step()
        self.losses.append(float(loss.detach()))

    def state_dict(self) -> dict[str, Any]:
        """Everything online learning continues from: head, optimiser, label memory and both RNGs."""
        return {"head": self.head.state_dict(), "opt": self._opt.state_dict(), "steps": int(self.labels.n.sum()),
                "labels": self.labels.state_dict(), "rng": self._rng.bit_generator.state, "gen": self._gen.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output (a state with only ``head`` and ``opt`` restores those)."""
        self.head.load_state_dict(state["head"])
        self._opt.load_state_dict(state["opt"])
        if "labels" in state or "n" in state:  # "n", "x", "y": a one-ring memory saved before LabelMemory
            self.labels.load_state_dict(state.get("labels", state))
            self._rng.bit_generator.state = state["rng"]
            self._gen.set_state(state["gen"])
