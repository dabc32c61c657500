"""Each domain's agent builder and evaluation hook, as :class:`~precondrl.experiments.registry.Domain` names them.

* :func:`build_discrete_agent` (MiniGrid): PPO + RND (SL: P_psi over phi, sigma at the
  observation's tail) or the MaskablePPO peer, on the env of the trained placement;
  :func:`rollout_discrete` evaluates it by :func:`~precondrl.experiments.runs.run_episodes` (SV:
  the verifier's masks, a blocked draw falling back to the policy's own best non-structural action).
* :func:`build_compound_agent` (Fetch): SAC + HER; SL's head lives in the training env and is saved
  beside the model; a baseline also records the SV curve on its weights. :func:`rollout_compound`
  evaluates its deterministic action.
* :func:`build_taxi_agent`, :func:`evaluate_taxi` (the taxi): the GNN + HER trainer, and its
  evaluation on held-out trips with the greedy and Dijkstra reference rows on the same trips (or,
  as ``<placement>_visited``, its policy with a visited set per leg: a variant).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from precondrl.agents.base import Agent
from precondrl.agents.runio import checkpoint_error
from precondrl.core.errors import CheckpointError, PrecondError
from precondrl.experiments.run_config import RunConfig

__all__ = ["SL_PLACEMENTS", "SV_PLACEMENTS", "build_compound_agent", "build_discrete_agent", "build_taxi_agent",
           "evaluate_taxi", "rollout_compound", "rollout_discrete", "taxi_method"]

T = TypeVar("T")
SV_PLACEMENTS = ("sv", "sv_block")  # verifiers on a baseline's weights (sv_block: no auto-firing)
SL_PLACEMENTS = ("sl", "sl_targets")  # compound SL: P_psi lives in the training env and is saved beside
VISITED = "_visited"  # a taxi run's placement with a visited set per leg (registry.VISITED_ROWS)


def _wrapper(env: Any, cls: type[T]) -> T:
    """The ``cls`` layer of a wrapper stack."""
    import gymnasium as gym

    layer = env
    while not isinstance(layer, cls):
        if not isinstance(layer, gym.Wrapper):
            raise PrecondError(f"no {cls.__name__} in the wrapper stack of {env}")
        layer = layer.env
    return layer


def build_discrete_agent(dom: Any, config: RunConfig, placement: str) -> Agent:
    """The run's agent (PPO + RND, or a peer such as MaskablePPO) on ``dom``'s env for ``placement``.

    ``placement`` is the trained one, or SV's at evaluation; an SL run's agent gets P_psi's
    :class:`~precondrl.agents.ppo_nets.SLSpec` (phi, sigma and g* at the observation's tail).
    """
    from precondrl.agents.ppo_nets import SLSpec
    from precondrl.experiments.registry import agent_spec

    kw = dom.env_kwargs(config.env_config)

    def make() -> Any:
        return dom.make_env(placement, max_steps=config.max_steps, **kw)

    extras: dict[str, Any] = {}
    if config.placement in SL_PLACEMENTS:
        bn = dom.make_bn()
        extras["sl"] = SLSpec(bn, tail=bn.feature_dim + bn.n_subgoals + 1)
    return agent_spec(config.agent).make(make, config.agent_config, seed=config.seed, steps=config.steps, **extras)


def build_compound_agent(dom: Any, config: RunConfig, placement: str) -> Agent:
    """SAC + HER for a compound-action domain; SL's head lives in the training env and is saved beside."""
    import torch

    from precondrl.agents.runio import CheckpointFiles
    from precondrl.experiments.registry import agent_spec
    from precondrl.placements.compound_learner import CompoundLearner

    placement = dom.trained_placement(config.placement)  # evaluation envs are built by rollout_compound
    seed = config.seed
    kw = dom.env_kwargs(config.env_config)
    agent: Any = agent_spec(config.agent).make(lambda: dom.make_env(placement, seed=seed, **kw), config.agent_config,
                                               seed=seed, steps=config.steps)
    cfg = agent.cfg
    if placement in SL_PLACEMENTS:
        if cfg.n_envs != 1:
            raise PrecondError(f"SL on {config.env_id} trains one P_psi inside its training env; "
                               f"n_envs={cfg.n_envs} would train {cfg.n_envs} heads and keep one: use n_envs=1")
        learner = _wrapper(agent.envs.envs[0], CompoundLearner)
        head = learner.head
        agent.eval_env_fns["main"] = lambda: dom.make_env(placement, sl_head=head, sl_training=False, **kw)

        def save_head(files: CheckpointFiles) -> None:  # sl_head.pt for evaluation, sl_learner.pt to resume
            # online learning; committed with the model, so the head is always the model's step's
            files.write(files.run / "sl_head.pt", lambda tmp: torch.save(head.state_dict(), tmp))
            files.write(files.run / "sl_learner.pt", lambda tmp: torch.save(learner.state_dict(), tmp))

        def resume_head(run: Path) -> None:
            path = run / "sl_learner.pt"
            if not path.exists():
                raise CheckpointError(f"{str(path)!r} is missing: an SL run resumes with its P_psi; "
                                      "train from scratch without --resume")
            try:
                learner.load_state_dict(torch.load(path, weights_only=False))
            except Exception as e:  # noqa: BLE001
                raise checkpoint_error(path, e, "SL learner") from e

        agent.on_save, agent.on_resume = save_head, resume_head
    if placement == "baseline":  # the SV curve: the baseline's weights under the verifier, same seeds
        agent.eval_env_fns["sv"] = lambda: dom.make_env("sv", **kw)
    return agent


def build_taxi_agent(dom: Any, config: RunConfig, placement: str) -> Agent:
    """The taxi's GNN + HER trainer for the run's placement (its files in the run's ``agent/`` folder)."""
    from precondrl.domains.astoria.gnn_agent import GNNRunAgent
    from precondrl.domains.astoria.gnn_config import GNNHERConfig

    return GNNRunAgent(GNNHERConfig(**{**config.agent_config, "placement": config.placement}))


def rollout_compound(run: Path, config: RunConfig, agent: Any, dom: Any, placement: str, episodes: int, seed: int,
                     tracer: Any, deterministic: bool) -> dict[str, Any]:
    """SAC's deterministic (mean) action, as is standard for Fetch, on ``episodes`` seeded episodes."""
    from precondrl.agents.sac_her import evaluate_success

    kw: dict[str, Any] = {}
    if placement in SL_PLACEMENTS:
        import torch

        head = agent.envs.envs[0].get_wrapper_attr("head")
        head.load_state_dict(torch.load(run / "sl_head.pt"))
        kw = {"sl_head": head, "sl_training": False}
    kw.update(dom.env_kwargs(config.env_config))
    res = evaluate_success(agent.model, lambda: dom.make_env(placement, tracer=tracer, **kw), episodes, seed,
                           obs_norm=agent.obs_norm)
    res["norm_return"] = None  # Fetch reports success itself
    return res


def rollout_discrete(run: Path, config: RunConfig, agent: Any, dom: Any, placement: str, episodes: int, seed: int,
                     tracer: Any, deterministic: bool) -> dict[str, Any]:
    """Success and normalised return over ``episodes`` seeded episodes (SV: the verifier's masks on the policy side)."""
    from precondrl.experiments.registry import agent_spec
    from precondrl.experiments.runs import run_episodes
    from precondrl.placements.wrappers import verifier_masks

    bn = dom.make_bn()
    redrawn = 0
    masking_peer = agent_spec(config.agent).uses_masks  # MaskablePPO: sb3's own sampler, within the env's masks

    def policy(obs: np.ndarray, masks: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        nonlocal redrawn
        if placement in SV_PLACEMENTS and masks is not None:
            kept, fallback = verifier_masks(bn, masks)
            own = agent.act(obs, None, deterministic=deterministic, u=u)  # what it would have run unwrapped
            redrawn += int((~kept[np.arange(len(own)), own]).sum())  # SV's blocks, done on the policy side
            return agent.act(obs, kept, deterministic=deterministic, u=u, fallback=fallback)
        return agent.act(obs, masks, deterministic=deterministic, u=u)

    # SV hands the policy what it would block, so a blocked proposal falls back to the policy's own best
    # non-structural action rather than to a no-op (a memoryless policy would re-propose it forever) or
    # to another structural action the policy did not choose; the Verifier still checks every action it
    # passes (and, for "sv", auto-fires a unique legal one).
    masks = placement in SV_PLACEMENTS or masking_peer or bool(config.agent_config.get("masked"))
    kw = dom.env_kwargs(config.env_config)
    res = run_episodes(lambda: dom.make_env(placement, max_steps=config.max_steps, tracer=tracer, **kw),
                       policy, episodes, seed, t_max=dom.t_max, use_masks=masks)
    if placement in SV_PLACEMENTS:
        res["trace_counts"]["redrawn"] = redrawn  # counted, not hidden: the verifier itself then blocks 0
    return res


def evaluate_taxi(run: Path, config: RunConfig, placement: str, episodes: int | None, seed: int,
                  deterministic: bool) -> dict[str, Any]:
    """The taxi agent on ``episodes`` held-out trips, plus the greedy and Dijkstra rows on the same trips.

    Writes ``eval_<row>.json`` for each row and the agent's ``trace_<placement>.jsonl`` (every pickup
    and dropoff with its rule and predicate values, for ``precondrl audit``); returns the agent's row.
    ``placement`` ``<trained>_visited`` evaluates the run's policy with a visited set per leg (a variant,
    :data:`~precondrl.experiments.registry.VISITED_ROWS`; the reference rows are not written again).

    Raises:
        PrecondError: ``placement`` is neither the one the run trained nor its ``_visited`` variant.
    """
    import json
    import time

    from precondrl.core.trace import JsonlTracer
    from precondrl.domains.astoria import make_eval_trips
    from precondrl.domains.astoria.experiment import evaluate_trainer, reference_rows
    from precondrl.domains.astoria.gnn_config import GNNHERConfig
    from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer

    visited = placement == f"{config.placement}{VISITED}"
    if placement != config.placement and not visited:
        raise PrecondError(f"taxi run {str(run)!r} trained {config.placement!r}; evaluate it as that or as "
                           f"{config.placement + VISITED!r}")
    t0 = time.perf_counter()
    trainer = GNNHERTrainer(GNNHERConfig(**{**config.agent_config, "placement": config.placement}), run_dir=run / "agent")
    trips = make_eval_trips(trainer.network, trainer.split, episodes or 5000, seed=seed)
    trace_path = run / f"trace_{placement}.jsonl"
    trace_path.unlink(missing_ok=True)
    with JsonlTracer(trace_path) as tracer:
        agent_row = evaluate_trainer(trainer, trips, tracer=tracer, avoid_revisits=visited)
    rows = {placement: agent_row}
    if not visited:
        rows.update(reference_rows(trainer.network, trips, horizon=trainer.config.horizon))
    out = {}
    for name, row in rows.items():
        res = {**row, "placement": name, "run_placement": config.placement, "env_id": config.env_id,
               "seed": config.seed, "env_steps": trainer.env_steps if name == placement else 0,
               "eval_seed": seed, "episodes": row["n_trips"], "norm_return": None,
               "wall_s": round(time.perf_counter() - t0, 1)}
        if name == placement:
            res["trace"] = trace_path.name
        (run / f"eval_{name}.json").write_text(json.dumps(res, indent=1))
        out[name] = res
    return out[placement]


def taxi_method(placement: str, config: dict[str, Any] | None) -> str:
    """The table method of a taxi run's ``placement``: its GoalVIN runs are the variants ``*_vin``.

    A run of ``sv``/``se``/``sl`` whose ``agent_config.arch`` is ``"vin"`` (GoalVIN, a value-iteration
    net with a built-in Bellman backup) is ``sv_vin``/``se_vin``/``sl_vin``; any other arch (the
    message-passing GNN, ``"mpnn"``, also when the config does not say) keeps the paper's name. A
    ``_visited`` evaluation keeps its suffix (``se_visited``; ``se_vin_visited`` for a GoalVIN run).
    """
    base = placement.removesuffix(VISITED)
    if base not in ("sv", "se", "sl"):
        return placement
    arch = ((config or {}).get("agent_config") or {}).get("arch", "mpnn")
    return (f"{base}_vin" if arch == "vin" else base) + placement[len(base):]
