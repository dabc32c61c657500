"""Run directories: train into one, evaluate from one. Training writes only into its own directory.

A run directory holds ``config.json`` (what was asked), ``meta.json`` (git commit, package
versions, timings), ``metrics.jsonl`` (one row per update), ``tb/`` (TensorBoard),
``checkpoint.pt`` (resumable, written atomically) and, after ``eval``, ``eval_<placement>.json``
plus ``trace_<placement>.jsonl`` (every structural firing, block and override).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import subprocess
import time
import warnings
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from precondrl.agents.base import Agent
from precondrl.agents.runio import atomic_write, checkpoint_error, recover_checkpoint, truncate_metrics
from precondrl.core.errors import CheckpointError, PrecondError
from precondrl.core.trace import EpisodeCounts, JsonlTracer, add_counts, episode_counts
from precondrl.experiments.apparatus import UnknownApparatusError, get_apparatus
from precondrl.experiments.domain_hooks import SL_PLACEMENTS, SV_PLACEMENTS
from precondrl.experiments.registry import (
    EVAL_ROWS,
    PLACEMENTS,
    REFERENCE_ROWS,
    Domain,
    ReferenceRowError,
    UnknownAgentError,
    UnknownPlacementError,
    agent_spec,
    get_domain,
)
from precondrl.experiments.run_config import RunConfig

__all__ = ["EVAL_SEED", "RESUME_KEYS", "SL_PLACEMENTS", "SV_PLACEMENTS", "EpisodePolicy", "cpu_model", "episode_draws",
           "evaluate_run", "load_agent", "read_config", "resolve_cell", "run_episodes", "train"]

EVAL_SEED = 1_000_000  # evaluation episodes use seeds EVAL_SEED + k, never used in training
RESUME_KEYS = frozenset({"checkpoint_every"})  # agent keys a resume may change: when files are written, not what trains


def _versions() -> dict[str, str]:
    # the CPU and the simulator build too: a Fetch action log replays bit for bit only where both match
    out = {"python": platform.python_version(), "cpu": cpu_model()}
    for pkg in ("precondrl", "numpy", "gymnasium", "minigrid", "torch", "stable-baselines3", "sb3-contrib",
                "sbx-rl", "jax", "mujoco", "gymnasium-robotics", "torch-geometric"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def cpu_model() -> str:
    """The CPU's name, family and model (``/proc/cpuinfo``), or what ``platform`` knows elsewhere."""
    try:
        with open("/proc/cpuinfo") as fh:  # the first processor's block
            pairs = [line.split(":", 1) for line in fh.read().split("\n\n")[0].splitlines() if ":" in line]
    except OSError:
        pairs = []
    info = {k.strip(): v.strip() for k, v in pairs}
    if "model name" not in info:
        return platform.processor() or platform.machine()
    return f"{info['model name']} (family {info.get('cpu family', '?')}, model {info.get('model', '?')})"


def _git_commit() -> str | None:
    try:
        res = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        commit = res.stdout.strip() if res.returncode == 0 else None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=5, cwd=Path(__file__).resolve().parent).stdout.strip()
        return f"{commit}{'-dirty' if dirty else ''}" if commit else None
    except (OSError, subprocess.SubprocessError):
        return None


def resolve_cell(dom: Domain, placement: str, agent: str | None = None) -> tuple[str, Any]:
    """The placement a run records and the agent's spec, checked before anything is written.

    A peer agent (``agent="maskable_ppo"``) is its own row: the run records its name as the
    placement. ``placement="maskable_ppo"`` still means that agent (the suites' and older
    command lines' spelling).

    Raises:
        ReferenceRowError: ``placement`` is an evaluation-only reference row (greedy, Dijkstra).
        UnknownPlacementError: ``placement`` is not a placement.
        UnknownAgentError: ``agent`` is unknown, or not one the domain trains.
    """
    if placement in REFERENCE_ROWS:
        raise ReferenceRowError(f"{placement!r} is a reference row: it is not trained; `precondrl eval` of any taxi "
                                "run writes it beside the agent's row")
    peers = {n: agent_spec(n).method for n in dom.agents if agent_spec(n).method is not None}
    peer = next((n for n, method in peers.items() if method == placement), None)
    if peer is not None and agent in (None, peer):
        agent = peer
    spec = agent_spec(dom.agent if agent is None else agent)
    if spec.name not in dom.agents:
        raise UnknownAgentError(f"{dom.env_id} trains {', '.join(dom.agents)}, not {spec.name!r}: use --agent with one "
                                "of them")
    if spec.method is not None:
        return spec.method, spec
    if placement not in PLACEMENTS:
        raise UnknownPlacementError(f"unknown placement {placement!r}; use one of {', '.join(PLACEMENTS)} (or "
                                    f"--agent {' / '.join(peers) or 'NAME'} for a peer agent's row)")
    return placement, spec


def _build_agent(config: RunConfig | dict[str, Any], eval_placement: str | None = None) -> Agent:
    """The run's agent on the env of ``eval_placement`` (default: the placement it trains), not yet loaded."""
    cfg = config if isinstance(config, RunConfig) else RunConfig.from_dict(config)
    dom = get_domain(cfg.env_id)
    assert dom.build_agent is not None, dom.env_id
    return dom.build_agent(dom, cfg, eval_placement or dom.trained_placement(cfg.placement))  # type: ignore[no-any-return]


_build_sac = _build_agent  # the name the Fetch action-log scripts (benchmarks/fetch/) import


def _agent_config(agent: str, steps: int, seed: int, overrides: dict[str, Any]) -> dict[str, Any]:
    """The agent's config for ``config.json`` (:meth:`~precondrl.agents.base.AgentSpec.config`)."""
    return agent_spec(agent).config(steps, seed, overrides)  # type: ignore[no-any-return]


def read_config(run: str | Path) -> dict[str, Any]:
    """The ``config.json`` of a run directory.

    Raises:
        CheckpointError: there is no run in ``run``.
    """
    path = Path(run) / "config.json"
    if not path.exists():
        raise CheckpointError(f"{str(run)!r} is not a run directory: it has no config.json (no run was started there)")
    config: dict[str, Any] = json.loads(path.read_text())
    return config


def _resumed_config(run: Path, env_id: str, placement: str, steps: int, seed: int, max_steps: int | None,
                    overrides: dict[str, Any], env_config: dict[str, Any] | None,
                    apparatus: str | None = None) -> RunConfig:
    """The stored config of ``run``, checked against what the resume asks for.

    A resume continues the run as it was started. Only :data:`RESUME_KEYS` may change, because
    they change when files are written, not what is trained; the change is saved in ``config.json``.
    """
    config = read_config(run)
    asked = {"env_id": env_id, "placement": placement, "steps": steps, "seed": seed, "max_steps": max_steps,
             "env_config": env_config or None, "apparatus": apparatus}
    differ = {k: v for k, v in asked.items() if v is not None and v != config.get(k)}
    if differ:
        stored = ", ".join(f"{k}={config.get(k)!r}" for k in differ)
        raise PrecondError(f"{str(run)!r} was started with {stored}; --resume continues it as it was, not with "
                           f"{', '.join(f'{k}={v!r}' for k, v in differ.items())}: pass the run's own values "
                           "(or leave them out on the command line), or train a new run with --out elsewhere")
    changing = sorted(set(overrides) - RESUME_KEYS)
    if changing:
        raise PrecondError(f"--set {', '.join(changing)} on --resume would change what the run trains; a resume "
                           f"accepts only {', '.join(sorted(RESUME_KEYS))}: train a new run with --out elsewhere")
    for k, v in overrides.items():
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise PrecondError(f"--set {k}={v!r}: {k} is a positive whole number")
    if overrides:
        config["agent_config"] = {**config["agent_config"], **overrides}
        _write_json(run / "config.json", config)
    return RunConfig.from_dict(config)


def _write_json(path: Path, obj: Any) -> None:
    """``config.json``, ``meta.json``: written atomically, so a killed run never leaves half of one."""
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=2)))


def _checkpoint_path(run: Path, config: RunConfig) -> Path:
    """Where the run's agent keeps its (last) checkpoint."""
    return run / agent_spec(config.agent).checkpoint


def _resume_or_restart(run: Path, config: RunConfig) -> bool:
    """Whether a ``--resume`` has a checkpoint to resume from.

    A run killed before its first checkpoint has none: it starts over (same seed, so the same run),
    its rows and events dropped.
    """
    ckpt = _checkpoint_path(run, config)
    recover_checkpoint(ckpt.parent)  # a checkpoint whose commit was interrupted (SAC+HER's files): finish it
    if ckpt.exists():
        return True
    warnings.warn(f"{str(run)!r} has no checkpoint yet ({ckpt.name}: it was stopped before its first one); "
                  "--resume starts it over with its own config and seed", stacklevel=3)
    truncate_metrics(run / "metrics.jsonl", -1)
    truncate_metrics(run / "agent" / "metrics.jsonl", -1, key="env_steps")
    shutil.rmtree(run / "tb", ignore_errors=True)
    return False


def train(env_id: str, placement: str, steps: int, seed: int, out: str | Path | None = None, *,
          resume: bool = False, progress: bool = True, max_steps: int | None = None,
          agent_overrides: dict[str, Any] | None = None, env_config: dict[str, Any] | None = None,
          agent: str | None = None, apparatus: str | None = None) -> Path:
    """Train one (ENV, placement, seed) cell into a run directory and return it.

    ``env_config``: domain options (e.g. Fetch thresholds), validated here and kept in ``config.json``.
    ``agent``: one of the domain's agents (default: its own); a peer agent (``maskable_ppo``) is its own row.
    ``apparatus``: a named apparatus of the ENV (:mod:`~precondrl.experiments.apparatus`): its agent
    overrides and domain options, under ``agent_overrides`` and ``env_config``; its name is kept in ``config.json``.

    Raises:
        UnknownEnvError: unknown ENV id.
        ReferenceRowError, UnknownPlacementError, UnknownAgentError: a reference row, an unknown placement
            or agent (before anything is written).
        UnknownApparatusError: ``apparatus`` is not one of the ENV's (before anything is written).
        CheckpointError: ``resume`` without a run in ``out``, or with a checkpoint that cannot be read
            (a run stopped before its first checkpoint has none: ``resume`` then starts it over, warning).
        PrecondError: the directory already holds a run and ``resume`` is False; or a resume asks for
            another placement, seed, steps, horizon or domain options than the run's, or for an
            ``agent_overrides`` key outside :data:`RESUME_KEYS`.
    """
    dom = get_domain(env_id)
    placement, spec = resolve_cell(dom, placement, agent)
    app = None if apparatus is None else get_apparatus(env_id, apparatus)
    if app is not None and app.agent != spec.name:
        raise UnknownApparatusError(f"apparatus {app.name!r} configures {app.agent}, not {spec.name}")
    run = Path(out) if out is not None else Path("runs") / env_id / f"{placement}-s{seed}"
    cfg_path = run / "config.json"
    if resume:
        config = _resumed_config(run, env_id, placement, steps, seed, max_steps, agent_overrides or {}, env_config,
                                 apparatus)
    else:
        if app is not None:
            agent_overrides, env_config = app.overrides(agent_overrides), app.options(env_config) or None
        if cfg_path.exists():
            raise PrecondError(f"{str(run)!r} already holds a run; pass --resume to continue it or --out elsewhere")
        agent_cfg = spec.config(steps, seed, agent_overrides or {})
        _check_env_options(dom, env_config)
        config = RunConfig(env_id, placement, steps, seed, max_steps or dom.t_max, dom.t_max, spec.name, agent_cfg,
                           dict(env_config) if env_config else None, apparatus)
        run.mkdir(parents=True, exist_ok=True)
        _write_json(cfg_path, config.to_dict())
    meta_path = run / "meta.json"
    try:
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    except ValueError as e:  # only by hand: it is written atomically
        raise checkpoint_error(meta_path, e, "run metadata") from e
    meta.setdefault("sessions", []).append({"git_commit": _git_commit(), "versions": _versions(),
                                            "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "resume": resume})
    _write_json(meta_path, meta)
    session = meta["sessions"][-1]
    if resume and not _resume_or_restart(run, config):
        resume = False
        session["restarted"] = True  # --resume found no checkpoint: trained from the start
    session["raw_env_steps_per_s_before"] = raw_env_rate(env_id)
    t0 = time.perf_counter()
    learner = _build_agent(config)
    learner.learn(run, resume=resume, progress=progress)
    return _finish(run, meta, session, env_id, learner.session_steps, t0)


def _finish(run: Path, meta: dict[str, Any], session: dict[str, Any], env_id: str, trained: int, t0: float) -> Path:
    """Record wall time, ``trained`` env steps, training steps/s beside the raw env's, and mark the run finished."""
    wall = time.perf_counter() - t0
    session["raw_env_steps_per_s_after"] = raw_env_rate(env_id)
    session.update(wall_s=round(wall, 1), env_steps=trained, train_steps_per_s=round(trained / max(wall, 1e-9), 1))
    raw = 0.5 * (session["raw_env_steps_per_s_before"] + session["raw_env_steps_per_s_after"])
    session["train_to_raw_ratio"] = round(session["train_steps_per_s"] / raw, 3)
    meta["finished"] = True
    _write_json(run / "meta.json", meta)
    return run


def raw_env_rate(env_id: str, steps: int | None = None, seed: int = 0) -> float:
    """Steps/s of the plain env under random actions (measured beside training, same process).

    ``steps`` defaults to ``$PRECONDRL_RAW_RATE_STEPS`` or 3000 (the test suite sets a few hundred:
    the measurement, not the training, is what a short test run would spend its time on).
    """
    if steps is None:
        steps = int(os.environ.get("PRECONDRL_RAW_RATE_STEPS", "3000"))
    env = get_domain(env_id).make_env("raw")
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return round(rate, 1)


def load_agent(run_dir: str | Path, eval_placement: str | None = None) -> tuple[Any, dict[str, Any]]:
    """Rebuild a run's agent from its config and final checkpoint (and return ``config.json``'s dict)."""
    run = Path(run_dir)
    config = read_config(run)
    cfg = RunConfig.from_dict(config)
    agent = _build_agent(cfg, eval_placement)
    agent.load(_checkpoint_path(run, cfg))
    return agent, config


EpisodePolicy = Callable[[np.ndarray, "np.ndarray | None", np.ndarray], np.ndarray]


def episode_draws(seed: int) -> np.random.Generator:
    """The policy's random stream for the evaluation episode whose env is reset with ``seed``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))  # apart from the env's own stream


def run_episodes(make_env: Callable[[], Any], policy: EpisodePolicy, episodes: int, seed: int, n_envs: int = 16,
                 t_max: int | None = None, use_masks: bool = False) -> dict[str, Any]:
    """Run exactly ``episodes`` episodes with seeds ``seed .. seed + episodes - 1`` (no length bias).

    ``policy(obs_batch, masks_or_None, u) -> actions``, where ``u`` holds two uniforms per row from
    that episode's own generator (seeded by the episode's seed), so an episode's trajectory does not
    depend on ``n_envs`` or on the other episodes in its batch, and two placements evaluated on the
    same seeds share their random draws. Returns success rate, normalised return (paper: success x
    (1 - 0.9 t_bar / t_max), t_bar = mean solved length), per-episode lists and summed trace counts.
    """
    n_envs = min(n_envs, episodes)
    envs = [make_env() for _ in range(n_envs)]
    next_seed = 0
    active: list[int | None] = [None] * n_envs
    obs: list[Any] = [None] * n_envs
    lengths: dict[int, int] = {}
    results: dict[int, tuple[bool, int, float]] = {}
    counts = EpisodeCounts()
    draws: dict[int, np.random.Generator] = {}  # env slot -> its current episode's generator

    def start(i: int) -> None:
        nonlocal next_seed
        obs[i], _ = envs[i].reset(seed=seed + next_seed)
        draws[i] = episode_draws(seed + next_seed)
        active[i], lengths[next_seed] = next_seed, 0
        next_seed += 1

    for i in range(n_envs):
        if next_seed < episodes:
            start(i)
    while any(a is not None for a in active):
        idx = [i for i, a in enumerate(active) if a is not None]
        batch = np.stack([obs[i] for i in idx])
        masks = np.stack([envs[i].get_wrapper_attr("action_masks")() for i in idx]) if use_masks else None
        acts = policy(batch, masks, np.stack([draws[i].random(2) for i in idx]))
        for j, i in enumerate(idx):
            ep = active[i]
            assert ep is not None
            o, r, term, trunc, info = envs[i].step(int(acts[j]))
            lengths[ep] += 1
            obs[i] = o
            if term or trunc:
                results[ep] = (bool(r > 0), lengths[ep], float(r))
                add_counts(counts, episode_counts(info))
                if next_seed < episodes:
                    start(i)
                else:
                    active[i] = None
    for e in envs:
        e.close()
    succ = np.array([results[k][0] for k in range(episodes)])
    lens = np.array([results[k][1] for k in range(episodes)])
    rate = float(succ.mean())
    t_bar = float(lens[succ].mean()) if succ.any() else float("nan")
    norm = rate * (1 - 0.9 * t_bar / t_max) if (t_max and succ.any()) else 0.0
    return {"episodes": episodes, "success_rate": rate, "norm_return": norm, "mean_solved_length": t_bar,
            "mean_return": float(np.mean([results[k][2] for k in range(episodes)])), "trace_counts": counts,
            "success": succ.astype(int).tolist(), "lengths": lens.tolist()}


def _check_env_options(dom: Domain, options: dict[str, Any] | None) -> None:
    """Raise a :class:`PrecondError` naming a bad ``--env-set`` option of ``dom``."""
    try:
        dom.env_kwargs(options)
    except (TypeError, ValueError) as e:
        raise PrecondError(f"bad --env-set option: {e}") from e


def evaluate_run(run_dir: str | Path, episodes: int | None = None, seed: int = EVAL_SEED,
                 placement: str | None = None, deterministic: bool = False,
                 env_config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate a run on fresh seeds; ``placement="sv"`` on a baseline run applies the verifier.

    ``"sv_block"`` is the verifier without auto-firing (blocking only). ``env_config`` overrides
    domain options of the run's own (``--env-set``) for this evaluation only, e.g. the BN grounding
    a baseline's weights are verified under; the eval file records the options it ran with
    (``env_config``). A domain with its own evaluation protocol (the taxi) takes none.

    Writes ``eval_<placement>.json`` and ``trace_<placement>.jsonl`` into the run directory (the taxi,
    by the domain's own evaluation: also ``eval_<row>.json`` of the reference rows, on the same trips).

    Raises:
        UnknownPlacementError: ``placement`` is no evaluation row (:data:`~precondrl.experiments.registry.EVAL_ROWS`).
        PrecondError: the run cannot be evaluated as ``placement``, or ``env_config`` is bad or not taken.
    """
    run = Path(run_dir)
    config = RunConfig.from_json(run)
    dom = get_domain(config.env_id)
    if env_config:
        if dom.evaluate is not None:
            raise PrecondError(f"{config.env_id} evaluates its runs by its own protocol, which takes no --env-set "
                               f"options (got {sorted(env_config)}); evaluate without them")
        merged = {**(config.env_config or {}), **env_config}
        _check_env_options(dom, merged)  # before anything runs
        config = dataclasses.replace(config, env_config=merged)
    placement = placement or config.placement
    if placement not in EVAL_ROWS:
        raise UnknownPlacementError(f"unknown placement {placement!r}; use one of {', '.join(EVAL_ROWS)}")
    if dom.evaluate is not None:
        return dom.evaluate(run, config, placement, episodes, seed, deterministic)
    trained = dom.trained_placement(config.placement)
    is_sv = placement in SV_PLACEMENTS
    if is_sv and trained != "baseline":
        raise PrecondError(f"SV is evaluated on a BN-unaware (baseline) policy; {str(run)!r} trained {trained!r}")
    if not is_sv and placement not in (config.placement, trained):
        raise PrecondError(f"run {str(run)!r} trained {config.placement!r}; it can be evaluated as that or, "
                           "for a baseline, as 'sv'")
    env_placement = placement if is_sv else trained
    agent = _build_agent(config, env_placement)
    agent.load(_checkpoint_path(run, config))
    episodes = episodes or dom.eval_episodes
    trace_path = run / f"trace_{placement}.jsonl"
    trace_path.unlink(missing_ok=True)
    tracer = JsonlTracer(trace_path)
    t0 = time.perf_counter()
    assert dom.rollout is not None, dom.env_id
    res = dom.rollout(run, config, agent, dom, env_placement, episodes, seed, tracer, deterministic)
    tracer.close()
    steps = getattr(agent, "global_step", None)  # the checkpoint's own step count when the agent keeps one
    res.update({"placement": placement, "run_placement": config.placement, "env_id": config.env_id,
                "seed": config.seed, "env_steps": int(steps) if steps else _trained_steps(run, config),
                "eval_seed": seed, "env_config": dict(config.env_config) if config.env_config else None,
                "max_steps": config.max_steps, "t_max": dom.t_max,
                "deterministic": res.get("deterministic", deterministic),  # SAC: always its mean action
                "wall_s": round(time.perf_counter() - t0, 1), "trace": trace_path.name})
    (run / f"eval_{placement}.json").write_text(json.dumps(res, indent=1))
    return res


def _trained_steps(run: Path, config: RunConfig) -> int:
    """Env steps actually trained (last metrics row), not the requested budget."""
    last = None
    mpath = run / "metrics.jsonl"
    if mpath.exists():
        for line in mpath.read_text().splitlines():
            if line.strip():
                last = line
    return int(json.loads(last)["global_step"]) if last else int(config.steps)
