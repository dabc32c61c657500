"""Named training apparatus: an agent's ``--set`` overrides and a domain's ``--env-set`` options under one name.

``precondrl train ENV --apparatus NAME`` trains with an apparatus of :data:`APPARATUS`; keys given
with ``--set`` / ``--env-set`` on the same command line override the apparatus's. The run's
``config.json`` records the name (``apparatus``) beside the resulting ``agent_config``.
``precondrl config ENV`` lists an ENV's apparatus; ``precondrl config ENV --apparatus NAME``
prints the agent's fields with the apparatus's values.

Example:
    >>> from precondrl.experiments.apparatus import get_apparatus
    >>> app = get_apparatus("fetch-pick-place", "deep-utd2-ln-ebp-rank")
    >>> app.agent_overrides["her_priority"]
    'energy_rank'
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from precondrl.core.errors import PrecondError

__all__ = ["APPARATUS", "Apparatus", "UnknownApparatusError", "apparatus_of", "get_apparatus"]


class UnknownApparatusError(PrecondError, ValueError):
    """An ``--apparatus`` name the ENV does not define (the message lists the ones it does)."""


def _frozen(values: Mapping[str, Any]) -> Mapping[str, Any]:
    """A read-only copy (lists as tuples, so the apparatus cannot be changed through it)."""
    return MappingProxyType({k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


@dataclass(frozen=True)
class Apparatus:
    """One named training apparatus of one ENV.

    Attributes:
        name: its name (``--apparatus``; ``config.json``'s ``apparatus``).
        env: the ENV id it trains.
        agent: the agent whose config fields ``agent_overrides`` sets.
        agent_overrides: the agent's ``--set`` keys and their values.
        env_options: the domain's ``--env-set`` options ({} for none).
        description: one line: what it trains.
    """

    name: str
    env: str
    agent: str
    agent_overrides: Mapping[str, Any]
    env_options: Mapping[str, Any] = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "agent_overrides", _frozen(self.agent_overrides))
        object.__setattr__(self, "env_options", _frozen(self.env_options))

    def overrides(self, explicit: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The agent overrides a run trains with: the apparatus's, then ``explicit`` (``--set``) on top."""
        return {**_plain(self.agent_overrides), **(explicit or {})}

    def options(self, explicit: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The domain options a run trains with: the apparatus's, then ``explicit`` (``--env-set``) on top."""
        return {**_plain(self.env_options), **(explicit or {})}


def _plain(values: Mapping[str, Any]) -> dict[str, Any]:
    """The values as ``--set`` parses them (tuples as JSON lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}


def _fetch() -> tuple[Apparatus, ...]:
    env, agent = "fetch-pick-place", "sac_her"
    sbx = {"backend": "sbx", "train_freq": 16, "gradient_steps": 16}  # the first Fetch apparatus, under every other
    ln = {**sbx, "random_eps": 0.3, "policy_ema": 0.995, "critic_layer_norm": True}
    deep = {**ln, "gradient_steps": 32, "net_arch": [256, 256, 256]}
    rows: list[tuple[str, dict[str, Any], dict[str, Any], str]] = [
        ("sbx", sbx, {}, "sbx-rl's JAX SAC, 16 gradient steps every 16 env steps"),
        ("hover", sbx, {"hover": 0.04},
         "sbx; the reach leg aims 4 cm above the cube until within 2 cm of it in xy, then at the cube"),
        ("random-eps", {**sbx, "random_eps": 0.3}, {}, "sbx; 30 % of env steps take a uniform random action"),
        ("ema", {**sbx, "policy_ema": 0.995}, {}, "sbx; evaluates a Polyak average (0.995) of the actor"),
        ("ema-random-eps", {**sbx, "random_eps": 0.3, "policy_ema": 0.995}, {}, "random-eps and ema together"),
        ("ema-random-eps-ln", ln, {}, "ema-random-eps with a LayerNorm after each hidden layer of the critics"),
        ("ez-ln", {**ln, "random_eps": 0.1, "random_hold": 8}, {},
         "ema-random-eps-ln with each random action held 1-8 steps, random_eps=0.1"),
        ("utd2-ln", {**ln, "gradient_steps": 32}, {}, "ema-random-eps-ln with 2 gradient steps per env step"),
        ("utd4-ln", {**ln, "gradient_steps": 64}, {}, "ema-random-eps-ln with 4 gradient steps per env step"),
        ("deep-utd2-ln", deep, {}, "utd2-ln with three hidden layers of 256"),
        ("deep-utd2-ln-wide", deep, {"tau_reach": 0.04, "tau_below": 0.03, "tau_above": 0.02},
         "deep-utd2-ln with the grasp zone twice as large"),
        ("deep-utd2-ln-ebp", {**deep, "her_priority": "energy"}, {},
         "deep-utd2-ln replaying episodes in proportion to the cube's trajectory energy (EBP)"),
        ("deep-utd2-ln-ebp-rank", {**deep, "her_priority": "energy_rank"}, {},
         "deep-utd2-ln replaying episodes by the rank of their energy: the apparatus of the Fetch tables"),
        ("tqc-deep-utd2-ln", {**deep, "algo": "tqc"}, {}, "deep-utd2-ln on TQC instead of SAC"),
        ("sb3-ln", {**ln, "backend": "sb3", "train_freq": 1, "gradient_steps": 1}, {},
         "ema-random-eps-ln on SB3's torch SAC, one gradient step every env step"),
    ]
    return tuple(Apparatus(name, env, agent, over, opts, doc) for name, over, opts, doc in rows)


APPARATUS: Mapping[str, tuple[Apparatus, ...]] = MappingProxyType({"fetch-pick-place": _fetch()})
"""ENV id -> its named apparatus (an ENV not listed has none)."""


def apparatus_of(env: str) -> tuple[Apparatus, ...]:
    """The named apparatus of ``env`` (empty when it has none)."""
    return APPARATUS.get(env, ())


def get_apparatus(env: str, name: str) -> Apparatus:
    """The apparatus ``name`` of ``env``.

    Args:
        env: an ENV id.
        name: one of its apparatus' names.

    Returns:
        The apparatus.

    Raises:
        UnknownApparatusError: ``env`` defines no apparatus ``name`` (the message lists the ones it does).
    """
    known = apparatus_of(env)
    for app in known:
        if app.name == name:
            return app
    names = ", ".join(a.name for a in known) if known else "none"
    raise UnknownApparatusError(f"unknown apparatus {name!r} for {env}; its apparatus: {names} "
                                "(precondrl config ENV lists them)")
