"""Run directories: train into one, evaluate from one. Training writes only into its own directory.

A run directory holds ``config.json`` (what was asked), ``meta.json`` (git commit, package
versions, timings), ``metrics.jsonl`` (one row per update), ``tb/`` (TensorBoard),
``checkpoint.pt`` (resumable, written atomically) and, after ``eval``, ``eval_<placement>.json``
plus ``trace_<placement>.jsonl`` (every structural firing, block and override).
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict
from importlib import metadata
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from precondrl.agents.runio import atomic_write, checkpoint_error, recover_checkpoint, truncate_metrics
from precondrl.core.errors import CheckpointError, PrecondError
from precondrl.core.trace import EVENT_KINDS, JsonlTracer
from precondrl.experiments.registry import PLACEMENTS, get_domain
from precondrl.placements.wrappers import verifier_masks

T = TypeVar("T")

__all__ = ["EVAL_SEED", "RESUME_KEYS", "EpisodePolicy", "episode_draws", "evaluate_run", "load_agent", "read_config",
           "run_episodes", "train"]

EVAL_SEED = 1_000_000  # evaluation episodes use seeds EVAL_SEED + k, never used in training
SV_PLACEMENTS = ("sv", "sv_block")  # verifiers on a baseline's weights (sv_block: no auto-firing)
SL_PLACEMENTS = ("sl", "sl_targets")  # compound SL: P_psi lives in the training env and is saved beside
RESUME_KEYS = frozenset({"checkpoint_every"})  # agent keys a resume may change: when files are written, not what trains


def _versions() -> dict[str, str]:
    # the CPU and the simulator build too: a Fetch action log replays bit for bit only where both match
    out = {"python": platform.python_version(), "cpu": _cpu_model()}
    for pkg in ("precondrl", "numpy", "gymnasium", "minigrid", "torch", "stable-baselines3", "sb3-contrib",
                "sbx-rl", "jax", "mujoco", "gymnasium-robotics", "torch-geometric"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    return out


def _cpu_model() -> str:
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


def _check_placement(placement: str) -> None:
    if placement not in PLACEMENTS:
        raise PrecondError(f"unknown placement {placement!r}; use one of {', '.join(PLACEMENTS)}")


def _sl_spec(bn: Any) -> Any:
    from precondrl.agents.ppo_rnd import SLSpec

    return SLSpec(bn, tail=bn.feature_dim + bn.n_subgoals + 1)


def _train_placement(placement: str, agent: str = "ppo_rnd") -> str:
    # SV trains BN-unaware (exactly the baseline) and is applied at inference only; the taxi
    # trainer has its own BN-unaware SV mode (single legs, no gate)
    return "baseline" if placement in SV_PLACEMENTS and agent != "gnn_her" else placement


def _gnn_trainer(run: Path, config: dict[str, Any]) -> Any:
    from precondrl.domains.astoria.gnn_config import GNNHERConfig
    from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer

    cfg = GNNHERConfig(**{**config["agent_config"], "placement": config["placement"]})
    return GNNHERTrainer(cfg, run_dir=run / "agent")


def _wrapper(env: Any, cls: type[T]) -> T:
    """The ``cls`` layer of a wrapper stack."""
    import gymnasium as gym

    layer = env
    while not isinstance(layer, cls):
        if not isinstance(layer, gym.Wrapper):
            raise PrecondError(f"no {cls.__name__} in the wrapper stack of {env}")
        layer = layer.env
    return layer


def _build_sac(config: dict[str, Any]) -> Any:
    """SAC+HER for a compound-action domain; SL's head lives in the training env and is saved beside."""
    import torch

    from precondrl.agents.runio import CheckpointFiles
    from precondrl.agents.sac_her import SACHERAgent, SACHERConfig
    from precondrl.placements.compound_learner import CompoundLearner

    dom = get_domain(config["env_id"])
    cfg = SACHERConfig(**{**config["agent_config"], "net_arch": tuple(config["agent_config"]["net_arch"])})
    placement = _train_placement(config["placement"])
    seed = int(config["seed"])
    kw = dom.env_kwargs(config.get("env_config"))
    agent = SACHERAgent(lambda: dom.make_env(placement, seed=seed, **kw), cfg)
    if placement in SL_PLACEMENTS:
        if cfg.n_envs != 1:
            raise PrecondError(f"SL on {config['env_id']} trains one P_psi inside its training env; "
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


def _build_agent(config: dict[str, Any], eval_placement: str | None = None) -> Any:
    dom = get_domain(config["env_id"])
    if dom.agent == "sac_her":
        return _build_sac(config)
    placement = eval_placement or _train_placement(config["placement"])
    max_steps = int(config["max_steps"])
    kw = dom.env_kwargs(config.get("env_config"))

    def make() -> Any:
        return dom.make_env(placement, max_steps=max_steps, **kw)

    if config["placement"] == "maskable_ppo":
        from precondrl.agents.sb3 import MaskablePPOAgent

        return MaskablePPOAgent(make, seed=int(config["seed"]))
    from precondrl.agents.ppo_rnd import PPORND, PPORNDConfig

    cfg = PPORNDConfig(**config["agent_config"])
    sl = _sl_spec(dom.make_bn()) if config["placement"] == "sl" else None
    return PPORND(make, cfg, sl=sl)


def _agent_config(agent: str, steps: int, seed: int, overrides: dict[str, Any]) -> dict[str, Any]:
    if agent == "gnn_her":
        from precondrl.domains.astoria.gnn_config import GNNHERConfig

        fields = GNNHERConfig.__dataclass_fields__
        bad = [k for k in overrides if k not in fields or k in ("placement", "seed", "steps")]
        if bad:
            raise PrecondError(f"bad --set override {bad}; GNNHERConfig fields are: {', '.join(fields)}")
        return asdict(GNNHERConfig(steps=steps, seed=seed, **overrides))
    if agent == "sac_her":
        from precondrl.agents.sac_her import SACHERConfig

        cls: Any = SACHERConfig
    else:
        from precondrl.agents.ppo_rnd import PPORNDConfig

        cls = PPORNDConfig
    try:
        cfg = cls(total_steps=steps, seed=seed, **overrides)
    except TypeError as e:
        known = ", ".join(f for f in cls.__dataclass_fields__ if f not in ("total_steps", "seed"))
        raise PrecondError(f"bad --set override ({e}); {cls.__name__} fields are: {known}") from None
    d = asdict(cfg)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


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
                    overrides: dict[str, Any], env_config: dict[str, Any] | None) -> dict[str, Any]:
    """The stored config of ``run``, checked against what the resume asks for.

    A resume continues the run as it was started. Only :data:`RESUME_KEYS` may change, because
    they change when files are written, not what is trained; the change is saved in ``config.json``.
    """
    config = read_config(run)
    asked = {"env_id": env_id, "placement": placement, "steps": steps, "seed": seed, "max_steps": max_steps,
             "env_config": env_config or None}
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
    return config


def _write_json(path: Path, obj: Any) -> None:
    """``config.json``, ``meta.json``: written atomically, so a killed run never leaves half of one."""
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=2)))


def _checkpoint_path(run: Path, config: dict[str, Any]) -> Path:
    """Where the run's agent keeps its (last) checkpoint."""
    if config.get("agent") == "gnn_her":
        return run / "agent" / "checkpoint.pt"
    zipped = config["placement"] == "maskable_ppo" or config.get("agent") == "sac_her"
    return run / ("checkpoint.zip" if zipped else "checkpoint.pt")


def _resume_or_restart(run: Path, config: dict[str, Any]) -> bool:
    """Whether a ``--resume`` has a checkpoint to resume from. A run killed before its first
    checkpoint has none: it starts over (same seed, so the same run), its rows and events dropped."""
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
          agent_overrides: dict[str, Any] | None = None, env_config: dict[str, Any] | None = None) -> Path:
    """Train one (ENV, placement, seed) cell into a run directory and return it.

    ``env_config``: domain options (e.g. Fetch thresholds), validated here and kept in ``config.json``.

    Raises:
        UnknownEnvError: unknown ENV id.
        CheckpointError: ``resume`` without a run in ``out``, or with a checkpoint that cannot be read
            (a run stopped before its first checkpoint has none: ``resume`` then starts it over, warning).
        PrecondError: the directory already holds a run and ``resume`` is False; or a resume asks for
            another placement, seed, steps, horizon or domain options than the run's, or for an
            ``agent_overrides`` key outside :data:`RESUME_KEYS`.
    """
    dom = get_domain(env_id)
    _check_placement(placement)
    run = Path(out) if out is not None else Path("runs") / env_id / f"{placement}-s{seed}"
    cfg_path = run / "config.json"
    if resume:
        config = _resumed_config(run, env_id, placement, steps, seed, max_steps, agent_overrides or {}, env_config)
    else:
        if cfg_path.exists():
            raise PrecondError(f"{str(run)!r} already holds a run; pass --resume to continue it or --out elsewhere")
        agent_cfg = _agent_config(dom.agent, steps, seed, agent_overrides or {})
        try:
            dom.env_kwargs(env_config)
        except (TypeError, ValueError) as e:
            raise PrecondError(f"bad --env-set option: {e}") from e
        config = {"env_id": env_id, "placement": placement, "steps": steps, "seed": seed,
                  "max_steps": max_steps or dom.t_max, "t_max": dom.t_max,
                  "agent": "maskable_ppo" if placement == "maskable_ppo" else dom.agent,
                  "agent_config": agent_cfg, **({"env_config": dict(env_config)} if env_config else {})}
        run.mkdir(parents=True, exist_ok=True)
        _write_json(cfg_path, config)
    meta_path = run / "meta.json"
    try:
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    except ValueError as e:  # only by hand: it is written atomically
        raise checkpoint_error(meta_path, e, "run metadata") from e
    meta.setdefault("sessions", []).append({"git_commit": _git_commit(), "versions": _versions(),
                                            "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "resume": resume})
    _write_json(meta_path, meta)
    if placement in ("greedy", "dijkstra"):
        raise PrecondError(f"{placement!r} is a reference row: it is not trained; `precondrl eval` of any taxi run "
                           "writes it beside the agent's row")
    session = meta["sessions"][-1]
    if resume and not _resume_or_restart(run, config):
        resume = False
        session["restarted"] = True  # --resume found no checkpoint: trained from the start
    session["raw_env_steps_per_s_before"] = raw_env_rate(env_id)
    t0 = time.perf_counter()
    if dom.agent == "gnn_her":
        trainer = _gnn_trainer(run, config)
        step0 = trainer.env_steps
        trainer.train()
        return _finish(run, meta, session, env_id, trainer.env_steps - step0, t0)
    agent = _build_agent(config)
    if config["placement"] == "maskable_ppo":
        rows = agent.learn(int(config["steps"]), run, resume=resume, progress=progress)
    else:
        rows = agent.learn(run, resume=resume, progress=progress)
    trained = (rows[-1]["global_step"] - (rows[0]["global_step"] - _rows_step(rows))) if rows else 0
    return _finish(run, meta, session, env_id, trained, t0)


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


def _rows_step(rows: list[dict[str, Any]]) -> int:
    """Env steps of one update (the first row's global_step counts it)."""
    return rows[1]["global_step"] - rows[0]["global_step"] if len(rows) > 1 else rows[0]["global_step"]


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
    """Rebuild a run's agent from its config and final checkpoint."""
    run = Path(run_dir)
    config = read_config(run)
    agent = _build_agent(config, eval_placement)
    zipped = config["placement"] == "maskable_ppo" or config.get("agent") == "sac_her"
    agent.load(run / ("checkpoint.zip" if zipped else "checkpoint.pt"))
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
    counts = dict.fromkeys(EVENT_KINDS, 0)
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
                for k, v in info.get("precond", {}).get("episode", {}).items():
                    counts[k] += v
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


def evaluate_run(run_dir: str | Path, episodes: int | None = None, seed: int = EVAL_SEED,
                 placement: str | None = None, deterministic: bool = False) -> dict[str, Any]:
    """Evaluate a run on fresh seeds; ``placement="sv"`` on a baseline run applies the verifier
    (``"sv_block"``: the verifier without auto-firing, blocking only).

    Writes ``eval_<placement>.json`` and ``trace_<placement>.jsonl`` into the run directory.
    """
    run = Path(run_dir)
    config = read_config(run)
    placement = placement or config["placement"]
    _check_placement(placement)
    if config.get("agent") == "gnn_her":
        return _evaluate_taxi(run, config, placement, episodes or 5000, seed)
    trained = _train_placement(config["placement"])
    is_sv = placement in SV_PLACEMENTS
    if is_sv and trained != "baseline":
        raise PrecondError(f"SV is evaluated on a BN-unaware (baseline) policy; {str(run)!r} trained {trained!r}")
    if not is_sv and placement not in (config["placement"], trained):
        raise PrecondError(f"run {str(run)!r} trained {config['placement']!r}; it can be evaluated as that or, "
                           "for a baseline, as 'sv'")
    env_placement = placement if is_sv else trained
    agent, _ = load_agent(run, env_placement)
    dom = get_domain(config["env_id"])
    episodes = episodes or dom.eval_episodes
    trace_path = run / f"trace_{placement}.jsonl"
    trace_path.unlink(missing_ok=True)
    tracer = JsonlTracer(trace_path)
    t0 = time.perf_counter()
    if dom.agent == "sac_her":
        res = _evaluate_compound(run, config, agent, dom, env_placement, episodes, seed, tracer)
    else:
        res = _evaluate_discrete(agent, config, dom, env_placement, episodes, seed, tracer, deterministic)
    tracer.close()
    steps = getattr(agent, "global_step", None)  # the checkpoint's own step count when the agent keeps one
    res.update({"placement": placement, "run_placement": config["placement"], "env_id": config["env_id"],
                "seed": config["seed"], "env_steps": int(steps) if steps else _trained_steps(run, config),
                "eval_seed": seed,
                "max_steps": config["max_steps"], "t_max": dom.t_max,
                "deterministic": res.get("deterministic", deterministic),  # SAC: always its mean action
                "wall_s": round(time.perf_counter() - t0, 1), "trace": trace_path.name})
    (run / f"eval_{placement}.json").write_text(json.dumps(res, indent=1))
    return res


def _evaluate_taxi(run: Path, config: dict[str, Any], placement: str, episodes: int, seed: int) -> dict[str, Any]:
    """The taxi agent on ``episodes`` held-out trips, plus the greedy and Dijkstra rows on the same trips."""
    from precondrl.domains.astoria import make_eval_trips
    from precondrl.domains.astoria.experiment import evaluate_trainer, reference_rows

    if placement != config["placement"]:
        raise PrecondError(f"taxi run {str(run)!r} trained {config['placement']!r}; evaluate it as that")
    t0 = time.perf_counter()
    trainer = _gnn_trainer(run, config)
    trips = make_eval_trips(trainer.network, trainer.split, episodes, seed=seed)
    rows = {placement: evaluate_trainer(trainer, trips), **reference_rows(trainer.network, trips,
                                                                           horizon=trainer.config.horizon)}
    out = {}
    for name, row in rows.items():
        res = {**row, "placement": name, "run_placement": config["placement"], "env_id": config["env_id"],
               "seed": config["seed"], "env_steps": trainer.env_steps if name == placement else 0,
               "eval_seed": seed, "episodes": row["n_trips"], "norm_return": None,
               "trace_counts": {"illegal": int(row.get("illegal_firings", 0))},
               "wall_s": round(time.perf_counter() - t0, 1)}
        (run / f"eval_{name}.json").write_text(json.dumps(res, indent=1))
        out[name] = res
    return out[placement]


def _evaluate_compound(run: Path, config: dict[str, Any], agent: Any, dom: Any, placement: str, episodes: int,
                       seed: int, tracer: Any) -> dict[str, Any]:
    from precondrl.agents.sac_her import evaluate_success

    kw: dict[str, Any] = {}
    if placement in SL_PLACEMENTS:
        import torch

        head = agent.envs.envs[0].get_wrapper_attr("head")
        head.load_state_dict(torch.load(run / "sl_head.pt"))
        kw = {"sl_head": head, "sl_training": False}
    # SAC is evaluated with its deterministic (mean) action, as is standard for Fetch
    kw.update(dom.env_kwargs(config.get("env_config")))
    res = evaluate_success(agent.model, lambda: dom.make_env(placement, tracer=tracer, **kw), episodes, seed,
                           obs_norm=agent.obs_norm)
    res["norm_return"] = None  # Fetch reports success itself
    return res


def _evaluate_discrete(agent: Any, config: dict[str, Any], dom: Any, placement: str, episodes: int, seed: int,
                       tracer: Any, deterministic: bool) -> dict[str, Any]:
    bn = dom.make_bn()
    redrawn = 0

    def policy(obs: np.ndarray, masks: np.ndarray | None, u: np.ndarray) -> np.ndarray:
        nonlocal redrawn
        if config["placement"] == "maskable_ppo":  # sb3's own sampler (torch's global generator)
            return agent.act(obs, masks, deterministic=deterministic)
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
    masks = placement in SV_PLACEMENTS or config["placement"] == "maskable_ppo" or bool(config["agent_config"].get("masked"))
    kw = dom.env_kwargs(config.get("env_config"))
    res = run_episodes(lambda: dom.make_env(placement, max_steps=int(config["max_steps"]), tracer=tracer, **kw),
                       policy, episodes, seed, t_max=dom.t_max, use_masks=masks)
    if placement in SV_PLACEMENTS:
        res["trace_counts"]["redrawn"] = redrawn  # counted, not hidden: the verifier itself then blocks 0
    return res


def _trained_steps(run: Path, config: dict[str, Any]) -> int:
    """Env steps actually trained (last metrics row), not the requested budget."""
    last = None
    mpath = run / "metrics.jsonl"
    if mpath.exists():
        for line in mpath.read_text().splitlines():
            if line.strip():
                last = line
    return int(json.loads(last)["global_step"]) if last else int(config["steps"])
