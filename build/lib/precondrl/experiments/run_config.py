"""A run's ``config.json`` as a frozen, typed value: :class:`RunConfig`.

``precondrl train`` writes one per run directory; evaluation, resumes, tables and suites read it.
:meth:`RunConfig.to_json` writes exactly the keys (and key order) the file has always had, so a
config read with :meth:`RunConfig.from_json` and written again is the same file.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from precondrl.core.errors import CheckpointError, PrecondError

__all__ = ["RunConfig", "RunConfigError"]


class RunConfigError(PrecondError, ValueError):
    """A ``config.json`` that lacks a key or holds a value of the wrong type (the message names it)."""


_TYPES: dict[str, type | tuple[type, ...]] = {"env_id": str, "placement": str, "steps": int, "seed": int,
                                              "max_steps": int, "t_max": int, "agent": str, "agent_config": dict}


@dataclass(frozen=True)
class RunConfig:
    """What a run was asked to train (a run directory's ``config.json``).

    Attributes:
        env_id: precondrl's ENV id.
        placement: the trained placement, or a peer agent's own row (``maskable_ppo``).
        steps: the training budget in env steps.
        seed: the training seed.
        max_steps: the env horizon the run trained with.
        t_max: the horizon the normalised return divides by (the paper's).
        agent: the agent's name (``ppo_rnd``, ``maskable_ppo``, ``sac_her``, ``gnn_her``).
        agent_config: the agent's config dataclass as a dict (read-only by convention; :meth:`with_agent_config`).
        env_config: the domain's options (``--env-set``), or None.
        apparatus: the named apparatus it trained with (``--apparatus``,
            :mod:`~precondrl.experiments.apparatus`), or None.
    """

    env_id: str
    placement: str
    steps: int
    seed: int
    max_steps: int
    t_max: int
    agent: str
    agent_config: Mapping[str, Any] = field(default_factory=dict)
    env_config: Mapping[str, Any] | None = None
    apparatus: str | None = None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunConfig:
        """A config from ``config.json``'s dict.

        Raises:
            RunConfigError: a key is missing or has the wrong type.
        """
        for key, tp in _TYPES.items():
            if key not in d:
                raise RunConfigError(f"config.json has no {key!r} (keys: {', '.join(d)}); it was not written by "
                                     "precondrl train")
            if not isinstance(d[key], tp) or (tp is int and isinstance(d[key], bool)):
                raise RunConfigError(f"config.json's {key!r} must be {getattr(tp, '__name__', tp)}, got {d[key]!r}")
        env = d.get("env_config")
        apparatus = d.get("apparatus")
        if apparatus is not None and not isinstance(apparatus, str):
            raise RunConfigError(f"config.json's 'apparatus' must be str, got {apparatus!r}")
        return cls(d["env_id"], d["placement"], d["steps"], d["seed"], d["max_steps"], d["t_max"], d["agent"],
                   dict(d["agent_config"]), None if env is None else dict(env), apparatus)

    @classmethod
    def from_json(cls, run: str | Path) -> RunConfig:
        """The config of run directory ``run``.

        Raises:
            CheckpointError: there is no run in ``run``.
            RunConfigError: its ``config.json`` is not a run config.
        """
        path = Path(run) / "config.json"
        if not path.exists():
            raise CheckpointError(f"{str(run)!r} is not a run directory: it has no config.json (no run was started there)")
        return cls.from_dict(json.loads(path.read_text()))

    def to_dict(self) -> dict[str, Any]:
        """``config.json``'s dict (its keys in their order; ``env_config`` and ``apparatus`` only when there is one)."""
        out: dict[str, Any] = {"env_id": self.env_id, "placement": self.placement, "steps": self.steps, "seed": self.seed,
                               "max_steps": self.max_steps, "t_max": self.t_max, "agent": self.agent,
                               "agent_config": dict(self.agent_config)}
        if self.env_config:
            out["env_config"] = dict(self.env_config)
        if self.apparatus is not None:
            out["apparatus"] = self.apparatus
        return out

    def with_agent_config(self, **changes: Any) -> RunConfig:
        """This config with some agent-config entries changed (a resume's ``checkpoint_every``)."""
        return replace(self, agent_config={**self.agent_config, **changes})
