"""What every agent offers a run directory: the :class:`Agent` protocol and an :class:`AgentSpec` per agent.

An agent trains into a run directory (:meth:`Agent.learn`, resumable), acts on a batch of
observations (optionally within legal-action masks), saves and loads its checkpoint, whose file
the run directory names by :attr:`Agent.checkpoint`. Each agent module defines one ``SPEC``
(:class:`AgentSpec`): its name, its config dataclass, where its checkpoint lies in a run
directory and which config fields ``precondrl train`` fills from its own flags. Which env an
agent is given, and how a run of it is evaluated, is the domain's (``Domain.build_agent``,
``Domain.evaluate``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from precondrl.core.errors import PrecondError

__all__ = ["Agent", "AgentSpec", "BadOverrideError", "steps_from_rows"]


class BadOverrideError(PrecondError, ValueError):
    """A ``--set`` key the agent's config does not have, or one ``precondrl train`` fills itself."""


@runtime_checkable
class Agent(Protocol):
    """A trainable, resumable policy behind one run directory."""

    checkpoint: str
    """The checkpoint's path inside the run directory (``checkpoint.pt``, ``checkpoint.zip``, ``agent/checkpoint.pt``)."""

    def learn(self, run_dir: str | Path | None = None, *, resume: bool = False,
              progress: bool = False) -> list[dict[str, Any]]:
        """Train to the config's budget into ``run_dir`` (from its checkpoint with ``resume``); returns the metric rows."""
        ...

    def act(self, obs: np.ndarray, masks: np.ndarray | None = None, deterministic: bool = False) -> np.ndarray:
        """Actions for a batch of observations, within ``masks`` (N, n_actions) where given."""
        ...

    def save(self, path: str | Path) -> Any:
        """Write the checkpoint to ``path``."""
        ...

    def load(self, path: str | Path) -> None:
        """Load a checkpoint written by :meth:`save` (raises :class:`~precondrl.core.errors.CheckpointError`)."""
        ...

    @property
    def session_steps(self) -> int:
        """Env steps the last :meth:`learn` call trained."""
        ...


@dataclass(frozen=True)
class AgentSpec:
    """One agent as the experiments see it.

    Attributes:
        name: the agent's name (``--agent``; ``config.json``'s ``agent``).
        config_class: its config dataclass (keyword-constructible; ``__post_init__`` or ``validate`` checks it).
        checkpoint: its checkpoint's path inside a run directory.
        steps_field: the config field that holds the training budget.
        train_fields: config fields ``precondrl train`` fills from its own flags (``--set`` must not name
            them), mapped to the flag.
        method: the table row a run of it is (a peer agent such as MaskablePPO is its own row, recorded as
            the run's ``placement``); None: the run's placement names its row.
        validate: the config check to run after construction (None: the dataclass checks itself).
        build: ``build(make_env, config, *, seed, steps, **extras) -> Agent`` (see :meth:`make`).
        uses_masks: it acts within the env's ``action_masks()`` (a masking peer such as MaskablePPO).
    """

    name: str
    config_class: type[Any]
    checkpoint: str
    steps_field: str = "total_steps"
    train_fields: Mapping[str, str] = field(default_factory=lambda: {"total_steps": "--steps", "seed": "--seed"})
    method: str | None = None
    validate: Callable[[Any], None] | None = None
    build: Callable[..., Agent] | None = None
    uses_masks: bool = False

    def make(self, make_env: Callable[[], Any], config: Mapping[str, Any], *, seed: int, steps: int,
             **extras: Any) -> Agent:
        """The agent on ``make_env``'s envs with the run's config (``extras``: what the domain adds, e.g. SL's spec).

        Raises:
            PrecondError: the agent has no builder (a domain builds it itself).
        """
        if self.build is None:
            raise PrecondError(f"agent {self.name!r} has no builder of its own: its domain builds it")
        return self.build(make_env, config, seed=seed, steps=steps, **extras)

    def config(self, steps: int, seed: int, overrides: Mapping[str, Any]) -> dict[str, Any]:
        """The agent's config for ``config.json``: defaults, the budget, the seed and the ``--set`` overrides.

        Raises:
            BadOverrideError: an override names no field of the config, or a field the train flags fill.
        """
        fields = [f.name for f in dataclasses.fields(self.config_class)]
        bad = [k for k in overrides if k not in fields or k in self.train_fields]
        if bad:
            known = ", ".join(f for f in fields if f not in self.train_fields)
            raise BadOverrideError(f"bad --set override {bad}; {self.config_class.__name__} fields are: {known}")
        cfg = self.config_class(**{self.steps_field: steps, "seed": seed, **overrides})
        if self.validate is not None:
            self.validate(cfg)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cfg).items()}


def steps_from_rows(rows: list[dict[str, Any]]) -> int:
    """Env steps a session trained, from its metric rows' ``global_step`` (the first row counts one interval)."""
    if not rows:
        return 0
    interval = rows[1]["global_step"] - rows[0]["global_step"] if len(rows) > 1 else rows[0]["global_step"]
    return int(rows[-1]["global_step"] - (rows[0]["global_step"] - interval))
