"""Benchmarks by ENV id: how to build their envs, BN, agents and what the paper reported.

:data:`PLACEMENTS` are where a BN enters (what ``--placement`` trains); :data:`REFERENCE_ROWS` are
evaluation-only rows (the taxi's greedy walker and Dijkstra, written beside a taxi run's own row by
``precondrl eval``); :data:`AGENTS` names each agent's module, whose ``SPEC``
(:class:`~precondrl.agents.base.AgentSpec`) :func:`agent_spec` returns.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym

from precondrl.core.bn import PreconditionBN
from precondrl.core.errors import PrecondError, UnknownEnvError

__all__ = ["AGENTS", "DOMAINS", "EVAL_ROWS", "PLACEMENTS", "REFERENCE_ROWS", "VISITED_ROWS", "Domain", "ReferenceRowError",
           "UnknownAgentError", "UnknownPlacementError", "agent_spec", "get_domain"]

PLACEMENTS = ("baseline", "sv", "sv_block", "se", "se_targets", "sl", "sl_targets")
"""Where the BN enters an agent (``precondrl train --placement``; SV and SV-block evaluate a baseline's weights)."""
REFERENCE_ROWS = ("greedy", "dijkstra")
"""Evaluation-only rows: nothing is trained; ``precondrl eval`` of a taxi run writes them beside its row."""
VISITED_ROWS = ("sv_visited", "se_visited", "sl_visited")
"""Evaluation-only variants of a taxi run: its own placement's policy with a visited set per leg
(``precondrl eval RUN --placement se_visited`` on a run that trained ``se``)."""
AGENTS: dict[str, str] = {
    "ppo_rnd": "precondrl.agents.ppo_rnd",
    "maskable_ppo": "precondrl.agents.sb3",
    "sac_her": "precondrl.agents.sac_her",
    "gnn_her": "precondrl.domains.astoria.gnn_agent",
}
"""Agent name (``--agent``, ``config.json``'s ``agent``) -> the module whose ``SPEC`` describes it (imported when asked)."""
EVAL_ROWS = (*PLACEMENTS, "maskable_ppo", *REFERENCE_ROWS, *VISITED_ROWS)
"""What ``precondrl eval --placement`` accepts: the placements, a peer agent's own row, the reference rows, the
taxi's visited-set variants."""


class UnknownPlacementError(PrecondError, ValueError):
    """A ``--placement`` that is not one of :data:`PLACEMENTS` (the message lists them)."""


class ReferenceRowError(PrecondError, ValueError):
    """A reference row (:data:`REFERENCE_ROWS`) asked to be trained: it is only evaluated."""


class UnknownAgentError(PrecondError, ValueError):
    """An ``--agent`` that is not in :data:`AGENTS`, or not one the domain trains (the message lists them)."""


def agent_spec(name: str) -> Any:
    """The :class:`~precondrl.agents.base.AgentSpec` of agent ``name`` (its module is imported here).

    Raises:
        UnknownAgentError: ``name`` is not in :data:`AGENTS`.
    """
    import importlib

    if name not in AGENTS:
        raise UnknownAgentError(f"unknown agent {name!r}; use one of {', '.join(AGENTS)}")
    return importlib.import_module(AGENTS[name]).SPEC


@dataclass(frozen=True)
class Domain:
    """One benchmark.

    Attributes:
        env_id: precondrl's id (``minigrid-om-1dlh``).
        gym_id: the underlying Gymnasium id.
        make_env: ``(placement, max_steps=..., flat=..., tracer=...) -> env``.
        make_bn: builds the domain's precondition BN.
        t_max: horizon the normalised return divides by.
        paper: the paper's rows, ``{method: {env_steps, success_mean, success_std, norm_return}}`` (fractions,
            not percent; NaN where the paper gives none); the taxi's add its Table 3 route metrics
            ``dijkstra_match``, ``path_ratio`` and ``spl``.
        agent: the domain's agent (an :data:`AGENTS` name).
        eval_episodes: default evaluation episodes.
        env_options: ``options -> make_env keyword arguments`` for ``--env-set KEY=VALUE`` (kept in
            the run's ``config.json`` as ``env_config``); raises ``ValueError`` naming a bad key.
        agents: every agent the domain can train (``--agent``; ``agent`` is the default).
        build_agent: ``(domain, run config, env placement) -> Agent``: the agent of a run on the env of a
            placement (the trained one, or SV's at evaluation).
        rollout: ``(run, config, agent, domain, env placement, episodes, seed, tracer, deterministic) -> result``:
            one evaluation on seeded episodes (None: ``evaluate`` does the whole evaluation itself).
        evaluate: ``(run, config, placement, episodes, seed, deterministic) -> result``: the domain's whole
            evaluation of a run, result files included (None: the common traced evaluation with ``rollout``).
        trains_sv: its agent trains SV itself (BN-unaware, on the raw env) instead of SV evaluating a
            baseline's weights.
        method_of: ``(placement, config.json dict or None) -> table method`` (None: the placement names it;
            the taxi names its GoalVIN runs ``sv_vin`` / ``se_vin`` / ``sl_vin``).
        table_columns: the domain's extra table columns (``success_2cm``: the paper's Fetch success;
            ``policy``: the taxi's routing policy).
    """

    env_id: str
    gym_id: str
    make_env: Callable[..., gym.Env[Any, Any]]
    make_bn: Callable[[], PreconditionBN]
    t_max: int
    paper: dict[str, dict[str, float]] = field(default_factory=dict)
    agent: str = "ppo_rnd"
    eval_episodes: int = 500
    policy_label: str = "PPO + RND"
    env_options: Callable[[dict[str, Any]], dict[str, Any]] | None = None
    agents: tuple[str, ...] = ("ppo_rnd", "maskable_ppo")
    build_agent: Callable[..., Any] | None = None
    rollout: Callable[..., dict[str, Any]] | None = None
    evaluate: Callable[..., dict[str, Any]] | None = None
    trains_sv: bool = False
    method_of: Callable[[str, dict[str, Any] | None], str] | None = None
    table_columns: tuple[str, ...] = ()

    def trained_placement(self, placement: str) -> str:
        """The placement a run of ``placement`` trains (SV and SV-block train the baseline, unless ``trains_sv``)."""
        return "baseline" if placement in ("sv", "sv_block") and not self.trains_sv else placement

    def env_kwargs(self, options: dict[str, Any] | None) -> dict[str, Any]:
        """``make_env`` keyword arguments for a run's ``env_config`` (``{}`` when it has none)."""
        if not options:
            return {}
        if self.env_options is None:
            raise ValueError(f"{self.env_id} takes no env options, got {sorted(options)}")
        return self.env_options(options)


def _minigrid() -> Domain:
    from precondrl.domains import obstructed_maze as om
    from precondrl.experiments import domain_hooks as hooks

    paper = {
        "baseline": {"env_steps": 10e6, "success_mean": 0.888, "success_std": 0.061, "norm_return": 0.83},
        "sv": {"env_steps": 10e6, "success_mean": 0.900, "success_std": 0.084, "norm_return": 0.84},
        "se": {"env_steps": 10e6, "success_mean": 0.982, "success_std": 0.003, "norm_return": 0.92},
        "sl": {"env_steps": 10e6, "success_mean": 0.938, "success_std": 0.073, "norm_return": 0.88},
    }
    def options(cfg: dict[str, Any]) -> dict[str, Any]:
        bad = sorted(set(cfg) - {"bn_flip_p"})
        if bad:
            raise ValueError(f"unknown minigrid-om-1dlh env option(s) {bad}; the only one is bn_flip_p (a NoisyBN's "
                             "flip probability)")
        return {"bn_flip_p": float(cfg["bn_flip_p"])}

    return Domain("minigrid-om-1dlh", om.ENV_ID, om.make_env, om.make_bn, om.DEFAULT_MAX_STEPS, paper,
                  env_options=options, build_agent=hooks.build_discrete_agent, rollout=hooks.rollout_discrete)


def _fetch() -> Domain:
    from precondrl.domains import fetch
    from precondrl.experiments import domain_hooks as hooks

    # Figure 3a: all variants end near 97 %; SE/SL reach it at ~100k, the baseline at ~250k
    paper = {
        "baseline": {"env_steps": 250e3, "success_mean": 0.97, "success_std": float("nan"), "norm_return": float("nan")},
        "se": {"env_steps": 100e3, "success_mean": 0.97, "success_std": float("nan"), "norm_return": float("nan")},
        "sl": {"env_steps": 100e3, "success_mean": 0.97, "success_std": float("nan"), "norm_return": float("nan")},
    }

    def options(cfg: dict[str, Any]) -> dict[str, Any]:
        fields = fetch.FetchThresholds.__dataclass_fields__
        bad = sorted(set(cfg) - set(fields))
        if bad:
            raise ValueError(f"unknown fetch env option(s) {bad}; FetchThresholds fields are: {', '.join(fields)}")
        return {"thresholds": fetch.FetchThresholds(**cfg)}

    return Domain("fetch-pick-place", fetch.ENV_ID, fetch.make_env, fetch.make_bn, 50, paper, agent="sac_her",
                  eval_episodes=100, policy_label="SAC + HER", env_options=options, agents=("sac_her",),
                  build_agent=hooks.build_compound_agent, rollout=hooks.rollout_compound, table_columns=("success_2cm",))


def _astoria() -> Domain:
    from precondrl.domains import astoria
    from precondrl.experiments import domain_hooks as hooks

    nan = float("nan")
    # Table 3 (Figure 4b of the paper): "SV: GNN & 1M & 70.8 +- 2.2 & 76.4 & 1.03 & 0.68",
    # "SE: GNN & 1M & 68.4 +- 4.4 & 75.9 & 1.04 & 0.66", "SL: GNN & 6M & 64.0 +- 2.1 & 40.6 & 1.11 & 0.58"
    paper = {
        "sv": {"env_steps": 1e6, "success_mean": 0.708, "success_std": 0.022, "norm_return": nan,
               "dijkstra_match": 0.764, "path_ratio": 1.03, "spl": 0.68},
        "se": {"env_steps": 1e6, "success_mean": 0.684, "success_std": 0.044, "norm_return": nan,
               "dijkstra_match": 0.759, "path_ratio": 1.04, "spl": 0.66},
        "sl": {"env_steps": 6e6, "success_mean": 0.640, "success_std": 0.021, "norm_return": nan,
               "dijkstra_match": 0.406, "path_ratio": 1.11, "spl": 0.58},
    }
    return Domain("astoria-taxi", "precondrl/TaxiRouting-Astoria", astoria.make_env, astoria.make_bn, 200, paper,
                  agent="gnn_her", eval_episodes=5000, policy_label="GNN + HER", agents=("gnn_her",),
                  build_agent=hooks.build_taxi_agent, evaluate=hooks.evaluate_taxi, trains_sv=True,
                  method_of=hooks.taxi_method, table_columns=("policy",))


_FACTORIES: dict[str, Callable[[], Domain]] = {
    "minigrid-om-1dlh": _minigrid, "fetch-pick-place": _fetch, "astoria-taxi": _astoria,
}
_PLANNED: dict[str, str] = {}
DOMAINS = tuple(_FACTORIES)


def get_domain(env_id: str) -> Domain:
    """Look up a benchmark by ENV id.

    Raises:
        UnknownEnvError: the id is not registered (the message lists the ids that are).
    """
    if env_id in _FACTORIES:
        return _FACTORIES[env_id]()
    if env_id in _PLANNED:
        raise UnknownEnvError(f"ENV {env_id!r} is planned ({_PLANNED[env_id]}) but not implemented yet; "
                              f"available: {', '.join(DOMAINS)}")
    raise UnknownEnvError(f"unknown ENV {env_id!r}; available: {', '.join(DOMAINS)}")
