"""SL on a compound action: P_psi decides the structural slot from phi(s), sigma(s) (torch).

P_psi is a small MLP trained online by cross-entropy against the BN's slot-gate decision (the
label SE would execute); pi_theta supplies only the motion, so its action space is the motion
and the slot is part of the env's dynamics, exactly as under SE. At inference no mask is
applied: the head's argmax sets the slot and firings the gate would not allow are traced as
``illegal``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from precondrl.core.bn import PreconditionBN
from precondrl.core.trace import Tracer
from precondrl.placements.compound import CompoundEnforcer, SlotSpec
from precondrl.placements.learner import make_p_head

__all__ = ["CompoundLearner"]


class CompoundLearner(CompoundEnforcer):
    """SL wrapper: the slot is set by a learned head; while ``training`` the head learns the BN labels.

    Args:
        env, bn, slot, tracer: as for :class:`~precondrl.placements.compound.CompoundEnforcer`.
        seed: seeds the head's initialisation and its sampling.
        train_every: env steps between two gradient steps of P_psi.
        batch: samples per gradient step (drawn from the last ``memory`` steps).
        lr: Adam learning rate of P_psi.
        explore: while training, sample the slot from P_psi instead of taking its argmax.
        head: share an existing P_psi (e.g. the training env's, for an evaluation env).
        training: learn from the BN labels (False at inference: no labels, no mask).
    """

    placement = "sl"

    def __init__(self, env: gym.Env[Any, Any], bn: PreconditionBN, slot: SlotSpec, *, tracer: Tracer | None = None,
                 seed: int = 0, train_every: int = 10, batch: int = 128, memory: int = 20_000, lr: float = 1e-3,
                 explore: bool = True, head: Any = None, training: bool = True) -> None:
        import torch

        gym.utils.RecordConstructorArgs.__init__(
            self, bn=bn, slot=slot, tracer=tracer, seed=seed, train_every=train_every, batch=batch, memory=memory,
            lr=lr, explore=explore, head=head, training=training, _disable_deepcopy=True)
        super().__init__(env, bn, slot, tracer=tracer)
        gen = torch.Generator().manual_seed(seed)
        if head is None:
            with torch.random.fork_rng():
                torch.manual_seed(seed)
                head = make_p_head(bn.feature_dim, 1)  # logits over [no grasp, grasp]
        self.head = head
        self._opt = torch.optim.Adam(self.head.parameters(), lr=lr)
        self._gen = gen
        self.training = training
        self.explore = explore
        self.train_every, self.batch, self.memory = train_every, batch, memory
        self._x = np.zeros((memory, bn.feature_dim), np.float32)
        self._y = np.zeros(memory, np.int64)
        self._n = 0
        self._rng = np.random.default_rng(seed)
        self._still_left = 0
        self.losses: list[float] = []

    def to_env_action(self, action: Any, allowed: bool, reason: str) -> tuple[np.ndarray, str | None]:
        """The policy's motion with the slot set by the head P_psi (trained on the BN's label while ``training``)."""
        import torch

        motion = self._check(action, self._full_dim - 1)
        ev = self.evaluation
        with torch.no_grad():
            logits = self.head(torch.as_tensor(ev.features)[None])[0]
        if self.training and self.explore:
            fire = bool(torch.multinomial(torch.softmax(logits, -1), 1, generator=self._gen).item() == 1)
        else:
            fire = bool(logits.argmax().item() == 1)
        if self.training:
            self._learn(ev.features, int(allowed))
        starts = fire and not self._firing
        # SlotSpec.still from P_psi's own firing (no BN at inference): the arm stands still for the
        # first `window` steps of each closing
        self._still_left = self.slot.window if starts else (self._still_left if fire else 0)
        a = np.empty(self._full_dim, dtype=np.float32)
        a[self._keep] = 0.0 if self.slot.still and self._still_left > 0 else motion
        self._still_left = max(0, self._still_left - 1)
        a[self.slot.index] = self.slot.fire_value if fire else self.slot.idle_value
        return a, ("fired" if allowed else "illegal") if starts else None

    def _learn(self, x: np.ndarray, y: int) -> None:
        import torch
        import torch.nn.functional as F

        i = self._n % self.memory
        self._x[i], self._y[i] = x, y
        self._n += 1
        if self._n % self.train_every or self._n < self.batch:
            return
        idx = self._rng.integers(min(self._n, self.memory), size=self.batch)
        loss = F.cross_entropy(self.head(torch.from_numpy(self._x[idx])), torch.from_numpy(self._y[idx]))
        self._opt.zero_grad()
        loss.backward()
        self._opt.step()
        self.losses.append(float(loss.detach()))

    def state_dict(self) -> dict[str, Any]:
        """Everything online learning continues from: head, optimiser, label memory and both RNGs."""
        n = min(self._n, self.memory)
        return {"head": self.head.state_dict(), "opt": self._opt.state_dict(), "n": self._n,
                "x": self._x[:n].copy(), "y": self._y[:n].copy(), "rng": self._rng.bit_generator.state,
                "gen": self._gen.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output (a state with only ``head`` and ``opt`` restores those)."""
        self.head.load_state_dict(state["head"])
        self._opt.load_state_dict(state["opt"])
        if "n" in state:
            x, y = np.asarray(state["x"]), np.asarray(state["y"])
            if x.shape[1:] != self._x.shape[1:] or len(x) > self.memory:
                raise ValueError(f"label memory of shape {x.shape} does not fit this learner "
                                 f"(memory {self.memory}, feature_dim {self._x.shape[1]})")
            self._x[: len(x)], self._y[: len(y)] = x, y
            self._n = int(state["n"])
            self._rng.bit_generator.state = state["rng"]
            self._gen.set_state(state["gen"])
