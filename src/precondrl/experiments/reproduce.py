"""``precondrl reproduce``: train, evaluate and tabulate a whole suite of cells, locally or on a Ray cluster.

A **suite** is data: one TOML file per suite under ``benchmarks/suites/`` (``quick.toml``, ``paper.toml``; any
other ``.toml`` path works too). It lists its cells; each ``[[cells]]`` entry is one (env, method) row at one or
more seeds::

    name = "quick"
    banner = "quick suite: small budgets, not the paper's numbers"   # heads its tables and report
    runs = "runs/quick"                  # run directories (checkpoints): RUNS/[GROUP/]ENV/METHOD-sSEED
    results = "runs/quick/results"       # result files: RESULTS/[GROUP/]ENV/METHOD-sSEED
    report = "runs/quick/report"         # precondrl report's output

    [defaults."fetch-pick-place"]        # shared by every cell of that env (a cell's own keys win)
    set = { backend = "sbx", train_freq = 16 }

    [[cells]]
    env = "minigrid-om-1dlh"
    method = "baseline"                  # a trained placement (or maskable_ppo)
    seeds = [0, 1, 2]                    # or seed = 0
    steps = 100_000
    set = { n_envs = 16 }                # precondrl train --set KEY=VALUE
    env_set = {}                         # precondrl train --env-set KEY=VALUE
    verifiers = ["sv", "sv_block"]       # a baseline's extra precondrl eval --placement runs
    episodes = 100                       # precondrl eval --episodes (default: the domain's)
    num_cpus = 1                         # CPUs the cell needs (Ray's num_cpus; local --jobs slots)
    est_s = 120                          # expected wall seconds on one core (weights the overall ETA)
    group = ""                           # a subfolder of runs/results for a second set of the same cells

A **cell** is one (env, method, seed): it is trained with ``python -m precondrl.cli train`` (resumed with
``--resume`` when its run directory has a ``config.json`` but no finished ``meta.json``, skipped when
finished), evaluated with ``precondrl eval`` (a baseline also under each verifier; an evaluation already
written is not redone), and its result files (``config.json``, ``meta.json``, ``eval_*.json``,
``metrics.jsonl``, gzipped ``trace_*.jsonl``) are copied to ``RESULTS/[GROUP/]ENV/METHOD-sSEED/`` as
``benchmarks/cells.sh`` does. A cell whose result folder is complete is skipped. Each step is its own
subprocess (``OMP_NUM_THREADS`` = the cell's ``num_cpus`` unless set, as Ray does for a task; its output goes to
``reproduce.log`` in the run directory), so a cell killed at any point (Ctrl-C, a lost machine) resumes from its
checkpoint on the next ``precondrl reproduce``; a failed cell is reported and the others go on. At the end the
tables (``precondrl table ENV`` as ``table.txt`` and ``table.json``) are written beside the cells and
``precondrl report`` builds the report; a suite's ``banner`` heads both. ``RUNS/reproduce-SUITE.json`` records
every cell's outcome, wall clock and CPU seconds.

Backends: ``local`` runs up to ``--jobs`` CPUs' worth of cells at a time (default: every CPU); ``ray`` runs
every cell as a Ray task declaring its ``num_cpus``, on a local Ray instance (``ray.init(num_cpus=--jobs or
os.cpu_count())``) or, with ``--address``, on an existing cluster (install the ``ray`` extra:
``pip install -e '.[ray]'``).

**Shared storage.** Run directories and result folders are plain paths: with ``--address``, every Ray worker
writes them itself and the driver reads them (for its progress display, the tables and the report), so
``--runs`` and ``--results`` must be on a filesystem the driver and every worker node see at the same path
(NFS, a cluster volume), and every node needs this package installed in the same environment. A local Ray
instance or the local backend only needs the driver's own disk. Relative paths are taken from the working
directory of the driver (made absolute before a cell is sent anywhere).

Examples::

    precondrl reproduce --suite quick                    # every domain and placement, small budgets, <= 30 min
    precondrl reproduce --suite quick --env astoria-taxi --seeds 2
    precondrl reproduce --suite paper --backend ray --address auto --runs /shared/runs --results /shared/results
    precondrl reproduce --suite paper --dry-run          # each cell's state and commands, nothing run
"""

from __future__ import annotations

import gzip
import json
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol, TextIO

from precondrl.core.errors import PrecondError
from precondrl.experiments.registry import DOMAINS

__all__ = ["SUITES", "Cell", "CellJob", "CellOutcome", "Display", "PlainDisplay", "RichDisplay", "Suite",
           "SuiteError", "Summary", "cell_progress", "cell_state", "eval_commands", "load_suite", "make_display",
           "parse_suite", "plan", "reproduce", "run_cell", "select_cells", "train_command"]

SUITES = ("quick", "paper")
#: what each agent trains (SV on a PPO or SAC baseline is an evaluation of its weights: ``verifiers``)
TRAINED: dict[str, tuple[str, ...]] = {
    "ppo_rnd": ("baseline", "se", "sl", "maskable_ppo"),
    "sac_her": ("baseline", "se", "se_targets", "sl", "sl_targets"),
    "gnn_her": ("sv", "se", "sl"),
}
VERIFIERS: dict[str, tuple[str, ...]] = {"ppo_rnd": ("sv", "sv_block"), "sac_her": ("sv",), "gnn_her": ()}
#: each domain's agent (as in the registry; kept here so that reading a suite imports no domain)
AGENTS: dict[str, str] = {"minigrid-om-1dlh": "ppo_rnd", "fetch-pick-place": "sac_her", "astoria-taxi": "gnn_her"}
#: rough env steps/s of one training process and seconds of one evaluation, for the ETA of a cell without est_s
RATES: dict[str, tuple[float, float]] = {"minigrid-om-1dlh": (1500.0, 60.0), "fetch-pick-place": (40.0, 60.0),
                                         "astoria-taxi": (300.0, 60.0)}
SUITE_KEYS = frozenset({"name", "description", "banner", "runs", "results", "report", "defaults", "cells"})
CELL_KEYS = frozenset({"env", "method", "seed", "seeds", "steps", "set", "env_set", "verifiers", "episodes",
                       "num_cpus", "est_s", "group"})
DEFAULT_KEYS = CELL_KEYS - {"env", "method", "seed", "seeds", "group"}
RESERVED_SET = frozenset({"seed", "steps", "total_steps", "placement"})  # the cell's own fields
LOG_NAME = "reproduce.log"  # each cell's subprocess output, in its run directory
TRAIN_SHARE = 0.85  # of a cell's progress bar; its evaluations fill the rest


class SuiteError(PrecondError, ValueError):
    """A suite file or a ``precondrl reproduce`` option is wrong (the message names the value and the fix)."""


@dataclass(frozen=True)
class Cell:
    """One (env, method, seed) of a suite.

    Attributes:
        env: precondrl ENV id.
        method: the trained placement (``baseline``, ``se``, ``sl``, ``maskable_ppo``, ...).
        seed: training seed.
        steps: env steps to train.
        overrides: ``--set`` keys of ``precondrl train``.
        env_options: ``--env-set`` keys.
        verifiers: extra evaluations of a baseline's weights (``sv``, ``sv_block``).
        episodes: ``precondrl eval --episodes`` (None: the domain's default).
        num_cpus: CPUs the cell needs.
        est_s: expected wall seconds on one core (None: from :data:`RATES`).
        group: subfolder of the run and result roots (``"1m"``: a second set of the same cells).

    Example:
        >>> Cell("minigrid-om-1dlh", "se", 0, 50_000).key
        'minigrid-om-1dlh/se-s0'
    """

    env: str
    method: str
    seed: int
    steps: int
    overrides: Mapping[str, Any] = field(default_factory=dict)
    env_options: Mapping[str, Any] = field(default_factory=dict)
    verifiers: tuple[str, ...] = ()
    episodes: int | None = None
    num_cpus: float = 1.0
    est_s: float | None = None
    group: str = ""

    @property
    def name(self) -> str:
        """``METHOD-sSEED``, the cell's folder name."""
        return f"{self.method}-s{self.seed}"

    @property
    def key(self) -> str:
        """``[GROUP/]ENV/METHOD-sSEED``: where the cell lives under the run and result roots."""
        return "/".join(p for p in (self.group, self.env, self.name) if p)

    @property
    def row(self) -> tuple[str, str, str]:
        """The table row the cell is a seed of: ``(group, env, method)``."""
        return self.group, self.env, self.method

    @property
    def placements(self) -> tuple[str, ...]:
        """Every placement the cell is evaluated as (its own first)."""
        return (self.method, *self.verifiers)

    @property
    def weight(self) -> float:
        """Expected seconds of the cell (its ``est_s``, else from :data:`RATES`): its share of the overall ETA."""
        if self.est_s is not None:
            return float(self.est_s)
        rate, eval_s = RATES.get(self.env, (500.0, 60.0))
        return self.steps / rate + eval_s * len(self.placements)


@dataclass(frozen=True)
class Suite:
    """A parsed suite file (see the module docstring for the format)."""

    name: str
    cells: tuple[Cell, ...]
    description: str = ""
    banner: str | None = None
    runs: str = "runs/reproduce"
    results: str = "runs/reproduce/results"
    report: str | None = None
    source: str = "<suite>"


# --------------------------------------------------------------------------- reading a suite


def _where(source: str, index: int | None) -> str:
    return source if index is None else f"{source}, cell {index + 1}"


def _check_keys(table: Mapping[str, Any], allowed: frozenset[str], where: str) -> None:
    bad = sorted(set(table) - allowed)
    if bad:
        raise SuiteError(f"{where}: unknown key(s) {', '.join(map(repr, bad))}; the keys are {', '.join(sorted(allowed))}")


def _table(value: Any, what: str, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise SuiteError(f"{where}: {what} must be a table of KEY = VALUE (e.g. {what} = {{ lr = 0.001 }}), got {value!r}")
    return dict(value)


def _whole(value: Any, what: str, where: str, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SuiteError(f"{where}: {what} must be a whole number >= {minimum}, got {value!r}")
    return value


def _positive(value: Any, what: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or value <= 0:
        raise SuiteError(f"{where}: {what} must be a positive number, got {value!r}")
    return float(value)


def _seeds(entry: Mapping[str, Any], where: str) -> list[int]:
    if ("seed" in entry) == ("seeds" in entry):
        raise SuiteError(f"{where}: give exactly one of seed = N or seeds = [N, ...]")
    raw = [entry["seed"]] if "seed" in entry else entry["seeds"]
    if not isinstance(raw, list) or not raw:
        raise SuiteError(f"{where}: seeds must be a non-empty list of whole numbers (seeds = [0, 1, 2]), got {raw!r}")
    return [_whole(s, "a seed", where) for s in raw]


def _env_method(entry: Mapping[str, Any], where: str) -> tuple[str, str]:
    for key, example in (("env", "minigrid-om-1dlh"), ("method", "se")):
        if key not in entry:
            raise SuiteError(f"{where}: missing {key!r}; add {key} = \"{example}\"")
    env, method = entry["env"], entry["method"]
    if env not in DOMAINS:
        raise SuiteError(f"{where}: unknown env {env!r}; use one of {', '.join(DOMAINS)}")
    agent = AGENTS[env]
    if method in VERIFIERS[agent]:
        raise SuiteError(f"{where}: method {method!r} is not trained on {env}: it is the baseline's weights under the "
                         f"verifier; list it in the baseline cell instead (method = \"baseline\", verifiers = [\"{method}\"])")
    if method not in TRAINED[agent]:
        raise SuiteError(f"{where}: method {method!r} is not a trained method of {env}; use one of "
                         f"{', '.join(TRAINED[agent])}")
    return env, method


def _verifiers(value: Any, env: str, method: str, where: str) -> tuple[str, ...]:
    allowed = VERIFIERS[AGENTS[env]]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SuiteError(f"{where}: verifiers must be a list of placements (verifiers = [\"sv\"]), got {value!r}")
    if value and method != "baseline":
        raise SuiteError(f"{where}: verifiers {value!r} on a {method!r} cell; a verifier is evaluated on a baseline's "
                         "weights only: move them to the baseline cell or drop them")
    bad = [v for v in value if v not in allowed]
    if bad:
        raise SuiteError(f"{where}: unknown verifier(s) {bad} for {env}; use {', '.join(allowed) or 'none'}")
    return tuple(value)


def _overrides(value: Any, where: str) -> dict[str, Any]:
    table = _table(value, "set", where)
    bad = sorted(set(table) & RESERVED_SET)
    if bad:
        raise SuiteError(f"{where}: set {', '.join(bad)} is a field of the cell itself: use the cell's seed / steps / "
                         "method instead")
    return table


def _merged(entry: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """The entry over its env's defaults; ``set`` and ``env_set`` tables are merged key by key."""
    out = {**defaults, **entry}
    for key in ("set", "env_set"):
        if key in defaults and key in entry:
            out[key] = {**defaults[key], **entry[key]}
    return out


def _parse_entry(entry: Any, index: int, defaults: Mapping[str, Mapping[str, Any]], source: str) -> list[Cell]:
    where = _where(source, index)
    if not isinstance(entry, dict):
        raise SuiteError(f"{where}: a cell is a [[cells]] table, got {entry!r}")
    _check_keys(entry, CELL_KEYS, where)
    env, method = _env_method(entry, where)
    where = f"{where} ({env} {method})"
    e = _merged(entry, defaults.get(env, {}))
    if "steps" not in e:
        raise SuiteError(f"{where}: missing 'steps'; add steps = N (env steps to train)")
    episodes = e.get("episodes")
    group = e.get("group", "")
    if not isinstance(group, str) or "/" in group or group in (".", ".."):
        raise SuiteError(f"{where}: group must be a folder name (group = \"1m\"), got {group!r}")
    base = Cell(env=env, method=method, seed=0, steps=_whole(e["steps"], "steps", where, 1),
                overrides=_overrides(e.get("set", {}), where), env_options=_table(e.get("env_set", {}), "env_set", where),
                verifiers=_verifiers(e.get("verifiers", []), env, method, where),
                episodes=None if episodes is None else _whole(episodes, "episodes", where, 1),
                num_cpus=_positive(e.get("num_cpus", 1), "num_cpus", where),
                est_s=None if e.get("est_s") is None else _positive(e["est_s"], "est_s", where), group=group)
    return [replace(base, seed=s) for s in _seeds(entry, where)]


def _defaults(value: Any, source: str) -> dict[str, dict[str, Any]]:
    table = _table(value, "defaults", source)
    out = {}
    for env, d in table.items():
        where = f"{source}, [defaults.{env}]"
        if env not in DOMAINS:
            raise SuiteError(f"{where}: unknown env {env!r}; use one of {', '.join(DOMAINS)}")
        out[env] = _table(d, f"defaults.{env}", where)
        _check_keys(out[env], DEFAULT_KEYS, where)
    return out


def _text(data: Mapping[str, Any], key: str, default: str | None, source: str) -> str | None:
    value = data.get(key, default)
    if value is not None and not isinstance(value, str):
        raise SuiteError(f"{source}: {key} must be a string, got {value!r}")
    return value


def parse_suite(data: Mapping[str, Any], source: str = "<suite>") -> Suite:
    """A :class:`Suite` from the TOML table of a suite file.

    Args:
        data: the parsed TOML (``tomllib.load``).
        source: the file's name, for error messages.

    Returns:
        The suite, its cells expanded to one per seed.

    Raises:
        SuiteError: an unknown key, env, method or verifier, a missing field, a bad value or a cell listed twice;
            the message names it and says what to write instead.

    Example:
        >>> s = parse_suite({"name": "t", "cells": [{"env": "astoria-taxi", "method": "se", "seeds": [0, 1],
        ...                                         "steps": 1000}]})
        >>> [c.key for c in s.cells]
        ['astoria-taxi/se-s0', 'astoria-taxi/se-s1']
    """
    _check_keys(data, SUITE_KEYS, source)
    name = _text(data, "name", None, source)
    if not name:
        raise SuiteError(f"{source}: missing 'name'; add name = \"...\" (the suite's name, shown in its output)")
    entries = data.get("cells")
    if not isinstance(entries, list) or not entries:
        raise SuiteError(f"{source}: no [[cells]]; add at least one [[cells]] table with env, method, seed(s), steps")
    defaults = _defaults(data.get("defaults", {}), source)
    cells = [c for i, e in enumerate(entries) for c in _parse_entry(e, i, defaults, source)]
    seen: dict[str, int] = {}
    for c in cells:
        seen[c.key] = seen.get(c.key, 0) + 1
    twice = sorted(k for k, n in seen.items() if n > 1)
    if twice:
        raise SuiteError(f"{source}: cell(s) {', '.join(twice)} listed twice; keep one entry per (env, method, seed), "
                         "or give the second set its own group = \"...\"")
    return Suite(name=name, cells=tuple(cells), description=_text(data, "description", "", source) or "",
                 banner=_text(data, "banner", None, source), runs=_text(data, "runs", Suite.runs, source) or Suite.runs,
                 results=_text(data, "results", Suite.results, source) or Suite.results,
                 report=_text(data, "report", None, source), source=source)


def suite_path(spec: str | Path) -> Path:
    """The file of a suite: ``quick`` / ``paper`` from ``benchmarks/suites/``, or a ``.toml`` path.

    The suites folder is the working directory's, else this checkout's.

    Raises:
        SuiteError: no such suite.
    """
    text = str(spec)
    if text in SUITES or (not text.endswith(".toml") and "/" not in text):
        here = Path(__file__).resolve().parents[3] / "benchmarks" / "suites"
        for folder in (Path("benchmarks") / "suites", here):
            if (folder / f"{text}.toml").is_file():
                return folder / f"{text}.toml"
        raise SuiteError(f"unknown suite {text!r}: no benchmarks/suites/{text}.toml; use one of {', '.join(SUITES)} "
                         "or the path of a suite file (.toml)")
    path = Path(text)
    if not path.is_file():
        raise SuiteError(f"suite file {text!r} does not exist; pass {' or '.join(SUITES)} or an existing .toml file")
    return path


def load_suite(spec: str | Path) -> Suite:
    """Read and check a suite (see :func:`suite_path`, :func:`parse_suite`).

    Example:
        >>> s = load_suite("quick")
        >>> sorted({c.env for c in s.cells}) == sorted(DOMAINS)
        True
    """
    path = suite_path(spec)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SuiteError(f"{path}: not valid TOML ({e}); fix the file") from None
    return parse_suite(data, str(path))


def select_cells(suite: Suite, env: str | None = None, seeds: int | None = None) -> list[Cell]:
    """The cells to run: those of ``env`` (None: all), at seeds ``0 .. seeds - 1`` of every row (None: as listed).

    A row (group, env, method) run at more seeds than the suite lists repeats its highest listed seed's entry
    with the new seed.

    Raises:
        SuiteError: an unknown env, an env the suite has no cell of, or ``seeds < 1``.

    Example:
        >>> s = load_suite("quick")
        >>> sorted({c.seed for c in select_cells(s, "astoria-taxi", seeds=2)})
        [0, 1]
    """
    if env is not None and env not in DOMAINS:
        raise SuiteError(f"unknown --env {env!r}; use one of {', '.join(DOMAINS)}")
    cells = [c for c in suite.cells if env is None or c.env == env]
    if not cells:
        raise SuiteError(f"suite {suite.name!r} has no cell of {env}; its envs are "
                         f"{', '.join(sorted({c.env for c in suite.cells}))}")
    if seeds is None:
        return cells
    if seeds < 1:
        raise SuiteError(f"--seeds {seeds}: give a number of seeds >= 1 (seeds 0 .. N-1 of every row)")
    rows: dict[tuple[str, str, str], dict[int, Cell]] = {}
    for c in cells:
        rows.setdefault(c.row, {})[c.seed] = c
    out = []
    for by_seed in rows.values():
        last = by_seed[max(by_seed)]
        out += [by_seed.get(s, replace(last, seed=s)) for s in range(seeds)]
    return out


# --------------------------------------------------------------------------- commands


def _cli_value(value: Any) -> str:
    """A ``--set`` value as the CLI parses it back (JSON, a plain word left bare)."""
    if isinstance(value, str):
        try:
            json.loads(value)
        except ValueError:
            return value  # read back as this string
    return json.dumps(value, separators=(",", ":"))


def _pairs(table: Mapping[str, Any]) -> list[str]:
    return [f"{k}={_cli_value(v)}" for k, v in table.items()]


def train_command(cell: Cell, run: str | Path, resume: bool = False, python: str | None = None) -> list[str]:
    """The ``precondrl train`` command line of a cell.

    A resume passes only ``checkpoint_every``, which a resume may change, as ``benchmarks/cells.sh`` does.

    Example:
        >>> cell = Cell("astoria-taxi", "se", 1, 50_000, {"lr": 0.003, "checkpoint_every": 1000})
        >>> train_command(cell, "runs/x", python="python")[-3:]
        ['--set', 'lr=0.003', 'checkpoint_every=1000']
        >>> train_command(cell, "runs/x", resume=True, python="python")[-4:]
        ['--resume', '--no-progress', '--set', 'checkpoint_every=1000']
    """
    from precondrl.experiments.runs import RESUME_KEYS

    argv = [python or sys.executable, "-m", "precondrl.cli", "train", cell.env, "--placement", cell.method,
            "--seed", str(cell.seed), "--steps", str(cell.steps), "--out", str(run)]
    if resume:
        kept = {k: v for k, v in cell.overrides.items() if k in RESUME_KEYS}
        return [*argv, "--resume", "--no-progress"] + (["--set", *_pairs(kept)] if kept else [])
    argv.append("--no-progress")
    if cell.overrides:
        argv += ["--set", *_pairs(cell.overrides)]
    if cell.env_options:
        argv += ["--env-set", *_pairs(cell.env_options)]
    return argv


def eval_commands(cell: Cell, run: str | Path, python: str | None = None,
                  placements: Sequence[str] | None = None) -> list[list[str]]:
    """The ``precondrl eval`` command lines of a cell: its own placement, then each verifier on its weights.

    Example:
        >>> [c[-2:] for c in eval_commands(Cell("minigrid-om-1dlh", "baseline", 0, 10, verifiers=("sv",)), "r")]
        [['eval', 'r'], ['--placement', 'sv']]
    """
    out = []
    for p in cell.placements if placements is None else placements:
        argv = [python or sys.executable, "-m", "precondrl.cli", "eval", str(run)]
        if cell.episodes is not None:
            argv += ["--episodes", str(cell.episodes)]
        if p != cell.method:
            argv += ["--placement", p]
        out.append(argv)
    return out


# --------------------------------------------------------------------------- cell state


def _json(path: Path) -> dict[str, Any] | None:
    """A JSON object file, or None when it is missing or cut short (a killed writer)."""
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return obj if isinstance(obj, dict) else None


def _finished(folder: Path) -> bool:
    meta = _json(folder / "meta.json")
    return bool(meta and meta.get("finished"))


def _evaluated(folder: Path, placement: str) -> bool:
    return _json(folder / f"eval_{placement}.json") is not None


def _same(a: Any, b: Any) -> bool:
    norm = (lambda v: list(v) if isinstance(v, tuple | list) else v)
    return bool(norm(a) == norm(b))


def _mismatch(cell: Cell, config: Mapping[str, Any]) -> list[str]:
    """What of ``cell`` a run's ``config.json`` disagrees with (keys a resume may change aside)."""
    from precondrl.experiments.runs import RESUME_KEYS

    asked = {"env_id": cell.env, "placement": cell.method, "seed": cell.seed, "steps": cell.steps,
             "env_config": dict(cell.env_options) or None}
    out = [f"{k}={config.get(k)!r} (the suite: {v!r})" for k, v in asked.items() if not _same(config.get(k), v)]
    agent = config.get("agent_config") or {}
    out += [f"set {k}={agent.get(k)!r} (the suite: {v!r})" for k, v in cell.overrides.items()
            if k not in RESUME_KEYS and not _same(agent.get(k), v)]
    return out


def _check_config(cell: Cell, folder: Path) -> None:
    config = _json(folder / "config.json")
    if config is None:
        return
    bad = _mismatch(cell, config)
    if bad:
        raise SuiteError(f"{str(folder)!r} holds another cell than {cell.key}: {'; '.join(bad)}; move or delete it, or "
                         "pass --runs / --results elsewhere")


def cell_state(cell: Cell, run: Path, dest: Path) -> str:
    """What a cell still needs: ``done``, ``copy``, ``evaluate``, ``resume`` or ``train``.

    ``done``: its result folder is complete (skipped); ``copy``: trained and evaluated; ``evaluate``:
    trained; ``resume``: a run was started (its checkpoint is continued); ``train``: nothing yet.

    Raises:
        SuiteError: the run or result folder holds another cell (other seed, steps, method or ``--set`` keys).

    Example:
        >>> cell_state(Cell("astoria-taxi", "se", 0, 100), Path("/nonexistent/run"), Path("/nonexistent/res"))
        'train'
    """
    if _finished(dest) and all(_evaluated(dest, p) for p in cell.placements):
        _check_config(cell, dest)
        return "done"
    _check_config(cell, run)
    if _finished(run):
        return "copy" if all(_evaluated(run, p) for p in cell.placements) else "evaluate"
    return "resume" if (run / "config.json").exists() else "train"


def _last_row(path: Path) -> dict[str, Any] | None:
    """The last complete JSON line of a (growing) ``metrics.jsonl``."""
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            fh.seek(max(0, fh.tell() - 16384))
            lines = fh.read().splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict):
            return row
    return None


def trained_steps(run: Path) -> int:
    """Env steps a run has logged so far (PPO and SAC: ``metrics.jsonl``; the taxi trainer: ``agent/``)."""
    for path, key in ((run / "metrics.jsonl", "global_step"), (run / "agent" / "metrics.jsonl", "env_steps")):
        row = _last_row(path)
        if row is not None and isinstance(row.get(key), int | float):
            return int(row[key])
    return 0


def cell_progress(cell: Cell, run: Path, dest: Path) -> tuple[float, str]:
    """``(fraction done, what it is doing)`` of a cell, read from its files.

    Reading files works for any backend whose files the driver sees.

    Example:
        >>> cell_progress(Cell("astoria-taxi", "se", 0, 100), Path("/nonexistent/r"), Path("/nonexistent/d"))
        (0.0, 'training 0/100')
    """
    if _finished(dest) and all(_evaluated(dest, p) for p in cell.placements):
        return 1.0, "done"
    if not _finished(run):
        steps = min(trained_steps(run), cell.steps)
        return TRAIN_SHARE * steps / cell.steps, f"training {_short(steps)}/{_short(cell.steps)}"
    done = sum(_evaluated(run, p) for p in cell.placements)
    if done == len(cell.placements):
        return 0.99, "copying results"
    todo = next(p for p in cell.placements if not _evaluated(run, p))
    share = (1 - TRAIN_SHARE) * done / len(cell.placements)
    return TRAIN_SHARE + share, f"evaluating {todo} ({done + 1}/{len(cell.placements)})"


def _short(n: float) -> str:
    if n >= 1e6:
        return f"{n / 1e6:.3g}M"
    return f"{n / 1e3:.3g}k" if n >= 1e3 else str(int(n))


# --------------------------------------------------------------------------- running one cell


@dataclass(frozen=True)
class CellJob:
    """A cell with its absolute run and result folders: what a backend runs (picklable, for Ray)."""

    cell: Cell
    run: str
    dest: str
    state: str = "train"
    note: str = ""  # why a dry run found it in ``conflict``


@dataclass(frozen=True)
class CellOutcome:
    """How a cell ended: ``status`` is ``done``, ``skipped`` or ``failed`` (``error`` says why)."""

    key: str
    status: str
    wall_s: float = 0.0
    error: str | None = None
    log: str | None = None
    cpu_s: float = 0.0  # CPU seconds of its subprocesses (user + system): its cost on an idle core


class CellFailed(PrecondError, RuntimeError):
    """A step of a cell (a ``precondrl`` subprocess) exited non-zero (``cpu_s``: the CPU seconds it used)."""

    def __init__(self, message: str, cpu_s: float = 0.0) -> None:
        super().__init__(message)
        self.cpu_s = cpu_s


_LIVE: set[subprocess.Popen[bytes]] = set()  # subprocesses of this process's running cells
_LIVE_LOCK = threading.Lock()


def stop_cells() -> None:
    """Terminate every cell subprocess this process started (an interrupted ``reproduce``); they resume later."""
    with _LIVE_LOCK:
        procs = list(_LIVE)
    for p in procs:
        if p.poll() is None:
            p.terminate()


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def _wait(proc: subprocess.Popen[bytes]) -> tuple[int, float]:
    """The exit status of ``proc`` and its CPU seconds (0 where the OS has no ``wait4``)."""
    if not hasattr(os, "wait4"):
        return proc.wait(), 0.0
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_utime + usage.ru_stime


def _step_env(cell: Cell) -> dict[str, str]:
    """The environment of a cell's subprocesses: this one's, with ``OMP_NUM_THREADS`` = the cell's CPUs.

    Unless already set (as Ray sets it for a task): two cells on two cores then do not each spin a
    thread per core.
    """
    return {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", str(max(1, int(cell.num_cpus))))}


def _call(argv: list[str], log: Path, env: Mapping[str, str] | None = None) -> float:
    """Run one ``precondrl`` step, its output appended to ``log``; return its CPU seconds.

    Raises:
        CellFailed: it exited non-zero (the message ends with the log's last lines).
    """
    with log.open("ab") as fh:
        fh.write(f"\n$ {shlex.join(argv)}\n".encode())
        fh.flush()
        proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=None if env is None else dict(env))
        with _LIVE_LOCK:
            _LIVE.add(proc)
        try:
            rc, cpu = _wait(proc)
        finally:
            if proc.poll() is None:  # interrupted while waiting (a cancelled Ray task): leave nothing behind
                proc.terminate()
                proc.wait()
            with _LIVE_LOCK:
                _LIVE.discard(proc)
    if rc != 0:
        raise CellFailed(f"`{shlex.join(argv[1:])}` exited with {rc}; log {str(log)!r}:\n{_tail(log)}", cpu)
    return cpu


def _replace_with(dest: Path, write: Any) -> None:
    tmp = dest.with_name(dest.name + ".tmp")
    write(tmp)
    os.replace(tmp, dest)


def copy_results(run: Path, dest: Path) -> None:
    """Copy a cell's result files from its run folder to ``dest`` (as ``benchmarks/cells.sh`` does).

    Traces are gzipped with no name or time in the header, so the same trace gives the same bytes.
    ``meta.json`` goes last: a result folder with it is complete.
    """
    dest.mkdir(parents=True, exist_ok=True)
    files = [run / "config.json", *sorted(run.glob("eval_*.json"))]
    files += [m for m in (run / "metrics.jsonl", run / "agent" / "metrics.jsonl") if m.is_file()]
    for f in files:
        _replace_with(dest / f.name, lambda tmp, f=f: shutil.copyfile(f, tmp))
    for t in sorted(run.glob("trace_*.jsonl")):
        def gz(tmp: Path, t: Path = t) -> None:
            with t.open("rb") as src, tmp.open("wb") as raw, gzip.GzipFile("", "wb", fileobj=raw, mtime=0) as out:
                shutil.copyfileobj(src, out)
        _replace_with(dest / f"{t.name}.gz", gz)
    _replace_with(dest / "meta.json", lambda tmp: shutil.copyfile(run / "meta.json", tmp))


def run_cell(job: CellJob) -> CellOutcome:
    """Bring one cell to done: train or resume, evaluate what is not yet evaluated, copy the result files.

    Idempotent: it looks at the files again, whatever ``job.state`` says. Runs the steps as
    ``python -m precondrl.cli`` subprocesses of this process's interpreter (a Ray worker's own, on a cluster).

    Returns:
        The outcome (``failed`` with the failing step's log tail rather than raising, so that one cell's failure
        does not stop the others).

    Example:
        >>> run_cell(CellJob(Cell("astoria-taxi", "se", 0, 100), "/tmp/r", "/tmp/d", "done")).status
        'skipped'
    """
    if job.state == "done":
        return CellOutcome(job.cell.key, "skipped")
    t0 = time.monotonic()
    cell, run, dest = job.cell, Path(job.run), Path(job.dest)
    run.mkdir(parents=True, exist_ok=True)
    log, env = run / LOG_NAME, _step_env(cell)
    cpu = 0.0
    try:
        if not _finished(run):
            cpu += _call(train_command(cell, run, resume=(run / "config.json").exists()), log, env)
        todo = [p for p in cell.placements if not _evaluated(run, p)]
        for argv in eval_commands(cell, run, placements=todo):
            cpu += _call(argv, log, env)
        copy_results(run, dest)
    except (PrecondError, OSError) as e:
        cpu += getattr(e, "cpu_s", 0.0)
        return CellOutcome(cell.key, "failed", round(time.monotonic() - t0, 1), str(e), str(log), round(cpu, 1))
    return CellOutcome(cell.key, "done", round(time.monotonic() - t0, 1), log=str(log), cpu_s=round(cpu, 1))


def plan(cells: Iterable[Cell], runs: str | Path, results: str | Path, strict: bool = True) -> list[CellJob]:
    """Each cell's job: its absolute folders (``RUNS/KEY``, ``RESULTS/KEY``) and its :func:`cell_state`.

    Args:
        cells: the cells.
        runs: the run root.
        results: the result root.
        strict: raise on a folder holding another cell; False marks that cell's state ``conflict`` (a dry run).

    Raises:
        SuiteError: a folder holds another cell (``strict`` only).

    Example:
        >>> [j.state for j in plan([Cell("astoria-taxi", "se", 0, 100)], "/nonexistent/r", "/nonexistent/d")]
        ['train']
    """
    runs_root, res_root = Path(runs).resolve(), Path(results).resolve()
    jobs = []
    for c in cells:
        run, dest = runs_root / c.key, res_root / c.key
        try:
            jobs.append(CellJob(c, str(run), str(dest), cell_state(c, run, dest)))
        except SuiteError as e:
            if strict:
                raise
            jobs.append(CellJob(c, str(run), str(dest), "conflict", str(e)))
    return jobs


# --------------------------------------------------------------------------- progress display


@dataclass
class Snapshot:
    """The progress of every cell being run, and of all of them.

    ``fraction`` is weighted by each cell's :attr:`Cell.weight`; ``eta_s`` comes from the rate since
    the start (None until there is one).
    """

    cells: dict[str, tuple[float, str]]
    fraction: float
    eta_s: float | None
    done: int
    failed: int
    total: int


class Tracker:
    """Reads the progress of a set of jobs from their files and estimates the time left.

    Example:
        >>> t = Tracker(plan([Cell("astoria-taxi", "se", 0, 100)], "/nonexistent/r", "/nonexistent/d"))
        >>> t.snapshot().cells
        {'astoria-taxi/se-s0': (0.0, 'queued')}
    """

    def __init__(self, jobs: Sequence[CellJob]) -> None:
        self.jobs = [j for j in jobs if j.state != "done"]
        self.t0 = time.monotonic()
        self.outcomes: dict[str, CellOutcome] = {}
        self.started: set[str] = set()
        total = sum(j.cell.weight for j in self.jobs) or 1.0
        self.weights = {j.cell.key: j.cell.weight / total for j in self.jobs}
        self.start = self._fraction({j.cell.key: self._read(j)[0] for j in self.jobs})

    def _read(self, job: CellJob) -> tuple[float, str]:
        outcome = self.outcomes.get(job.cell.key)
        if outcome is not None:
            return (1.0, "done") if outcome.status == "done" else (0.0, "failed")
        frac, status = cell_progress(job.cell, Path(job.run), Path(job.dest))
        return (frac, status) if job.cell.key in self.started else (frac, "queued")

    def _fraction(self, progress: Mapping[str, float]) -> float:
        return sum(self.weights[k] * p for k, p in progress.items())

    def snapshot(self) -> Snapshot:
        """Every cell's ``(fraction, status)``, the overall fraction and the ETA."""
        cells = {j.cell.key: self._read(j) for j in self.jobs}
        frac = self._fraction({k: p for k, (p, _) in cells.items()})
        gained, elapsed = frac - self.start, time.monotonic() - self.t0
        eta = elapsed * (1 - frac) / gained if gained > 1e-6 and elapsed > 1 else None
        failed = sum(o.status == "failed" for o in self.outcomes.values())
        done = sum(o.status == "done" for o in self.outcomes.values())
        return Snapshot(cells, frac, eta, done, failed, len(self.jobs))


def _clock(seconds: float | None) -> str:
    if seconds is None:
        return "--:--:--"
    s = int(seconds)
    return f"{s // 3600:d}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Display(Protocol):
    """Where ``reproduce`` reports: events (a cell started, finished, failed) and periodic progress."""

    def event(self, text: str) -> None:
        """Report one event (a line)."""
        ...

    def update(self, snap: Snapshot) -> None:
        """Show the progress of every running cell and of all of them."""
        ...

    def close(self) -> None:
        """End the display (a live one stops redrawing)."""
        ...


class PlainDisplay:
    """One timestamped line per event and a progress line every ``interval_s`` seconds (for logs, CI, pipes).

    Example:
        >>> import io
        >>> d = PlainDisplay(io.StringIO())
        >>> d.event("minigrid-om-1dlh/se-s0 training")
        >>> "se-s0 training" in d.stream.getvalue()
        True
    """

    def __init__(self, stream: TextIO | None = None, interval_s: float = 60.0) -> None:
        self.stream = stream if stream is not None else sys.stdout
        self.interval_s = interval_s
        self._last = -float("inf")

    def event(self, text: str) -> None:
        """Print one timestamped line."""
        print(f"[{time.strftime('%H:%M:%S')}] {text}", file=self.stream, flush=True)

    def update(self, snap: Snapshot, force: bool = False) -> None:
        """Print the overall progress, ETA and each running cell's status, at most every ``interval_s``."""
        now = time.monotonic()
        if not force and now - self._last < self.interval_s:
            return
        self._last = now
        running = [f"{k} {s}" for k, (_, s) in snap.cells.items() if s not in ("done", "failed", "queued")]
        self.event(f"overall {100 * snap.fraction:.0f} % ({snap.done}/{snap.total} cells done"
                   + (f", {snap.failed} failed" if snap.failed else "") + f"), ETA {_clock(snap.eta_s)}"
                   + (f"; {'; '.join(running)}" if running else ""))

    def close(self) -> None:
        """Nothing to close."""


class RichDisplay:
    """A live ``rich`` progress display: one bar per cell and one overall, each with its ETA (a terminal only)."""

    def __init__(self, stream: TextIO | None = None) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                                 TimeElapsedColumn(), TimeRemainingColumn(), TextColumn("{task.fields[status]}"),
                                 console=Console(file=stream) if stream is not None else None, refresh_per_second=2)
        self.overall = self.progress.add_task("overall", total=1000, status="")
        self.tasks: dict[str, TaskID] = {}
        self.progress.start()

    def event(self, text: str) -> None:
        """Print one line above the bars."""
        self.progress.console.log(text)

    def update(self, snap: Snapshot) -> None:
        """Move every bar."""
        for key, (frac, status) in snap.cells.items():
            if key not in self.tasks:
                self.tasks[key] = self.progress.add_task(key, total=1000, status=status)
            self.progress.update(self.tasks[key], completed=1000 * frac, status=status)
        self.progress.update(self.overall, completed=1000 * snap.fraction,
                             status=f"{snap.done}/{snap.total} cells" + (f", {snap.failed} failed" if snap.failed else ""))

    def close(self) -> None:
        """Stop the live display."""
        self.progress.stop()


def make_display(stream: TextIO | None = None, interval_s: float = 60.0) -> Display:
    """A :class:`RichDisplay` on a terminal (when ``rich`` is installed), else a :class:`PlainDisplay`.

    Example:
        >>> import io
        >>> type(make_display(io.StringIO())).__name__
        'PlainDisplay'
    """
    out = stream if stream is not None else sys.stdout
    if getattr(out, "isatty", lambda: False)():
        try:
            return RichDisplay(stream)
        except ImportError:
            pass
    return PlainDisplay(out, interval_s)


# --------------------------------------------------------------------------- the driver


@dataclass
class Summary:
    """What a ``reproduce`` did: every cell's outcome, the tables and report written, the wall clock."""

    suite: str
    outcomes: list[CellOutcome]
    tables: list[str] = field(default_factory=list)
    report: str | None = None
    wall_s: float = 0.0
    errors: list[str] = field(default_factory=list)

    @property
    def exit_code(self) -> int:
        """0 when every cell is done and the outputs were written, else 1."""
        return 1 if self.errors or any(o.status == "failed" for o in self.outcomes) else 0


def _drive(jobs: Sequence[CellJob], backend: Any, display: Display, poll_s: float) -> list[CellOutcome]:
    """Feed the backend its jobs as CPUs free up, report progress until every job has ended."""
    tracker = Tracker(jobs)
    pending = list(tracker.jobs)
    outcomes = [CellOutcome(j.cell.key, "skipped") for j in jobs if j.state == "done"]
    try:
        while pending or backend.busy():
            while pending and backend.can_start(pending[0].cell.num_cpus):
                job = pending.pop(0)
                display.event(f"{job.cell.key}: {job.state} ({job.cell.steps} steps)")
                backend.submit(job)
                tracker.started.add(job.cell.key)
            for o in backend.wait(poll_s):
                tracker.outcomes[o.key] = o
                outcomes.append(o)
                display.event(f"{o.key}: {o.status} in {_clock(o.wall_s)} ({_clock(o.cpu_s)} CPU)"
                              + (f"\n{o.error}" if o.error else ""))
            display.update(tracker.snapshot())
    except BaseException as e:
        backend.stop()
        if isinstance(e, KeyboardInterrupt):
            display.event("interrupted: the running cells were stopped; the same command resumes them")
        raise
    if isinstance(display, PlainDisplay):
        display.update(tracker.snapshot(), force=True)
    return outcomes


def write_tables(cells: Iterable[Cell], results: str | Path, suite: str, banner: str | None) -> list[str]:
    """Write ``table.txt`` and ``table.json`` in ``RESULTS/[GROUP/]ENV/`` for every (group, env) of ``cells`` with results.

    ``table.txt`` is ``precondrl table ENV`` under the suite's banner; ``table.json`` the rows, each
    with ``suite`` and ``suite_note``.

    Returns:
        The paths of the text tables written.
    """
    from precondrl.experiments.tables import collect_rows, format_table

    written = []
    for group, env in sorted({(c.group, c.env) for c in cells}):
        root = Path(results) / group if group else Path(results)
        rows = collect_rows(env, root)
        if not rows:
            continue
        text = format_table(env, rows)
        (root / env / "table.txt").write_text((f"{banner}\n" if banner else "") + text + "\n")
        tagged = [{**r, "suite": suite, **({"suite_note": banner} if banner else {})} for r in rows]
        (root / env / "table.json").write_text(json.dumps(tagged, indent=1) + "\n")
        written.append(str(root / env / "table.txt"))
    return written


def _banner_report(page: Path, md: Path, banner: str) -> None:
    """Put the suite's banner under the report's title (HTML page and Markdown)."""
    import html

    text = page.read_text(encoding="utf-8")
    at = text.find("</h1>")
    if at >= 0:
        at += len("</h1>")
        note = f'\n<p class="suite-banner"><strong>{html.escape(banner)}</strong></p>'
        page.write_text(text[:at] + note + text[at:], encoding="utf-8")
    lines = md.read_text(encoding="utf-8").split("\n")
    md.write_text("\n".join([lines[0], "", f"**{banner}**", *lines[1:]]), encoding="utf-8")


def write_report(cells: Iterable[Cell], results: str | Path, out: str | Path, banner: str | None) -> str | None:
    """``precondrl report`` of the cells' envs (those outside a group) from ``results`` into ``out``.

    Returns:
        The page's path, or None when there is no ``precondrl report`` or nothing to report.
    """
    try:
        from precondrl.experiments.report import build_report
    except ImportError:
        return None
    envs = sorted({c.env for c in cells if not c.group and (Path(results) / c.env).is_dir()})
    if not envs:
        return None
    page, md = build_report({env: Path(results) for env in envs}, out)
    if banner:
        _banner_report(Path(page), Path(md), banner)
    return str(page)


def _manifest(path: Path, suite: Suite, summary: Summary, jobs: Sequence[CellJob], backend: str) -> None:
    states = {j.cell.key: j for j in jobs}
    cells = [{"key": o.key, "planned": states[o.key].state, "status": o.status, "wall_s": o.wall_s, "cpu_s": o.cpu_s,
              "error": o.error, "run": states[o.key].run, "results": states[o.key].dest} for o in summary.outcomes]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"suite": suite.name, "source": suite.source, "banner": suite.banner, "backend": backend,
                                "finished": time.strftime("%Y-%m-%dT%H:%M:%S"), "wall_s": summary.wall_s,
                                "cpu_s": round(sum(o.cpu_s for o in summary.outcomes), 1),
                                "tables": summary.tables, "report": summary.report, "errors": summary.errors,
                                "cells": cells}, indent=1) + "\n")


def _outputs(suite: Suite, cells: Sequence[Cell], results: Path, report: Path | None, summary: Summary,
             display: Display) -> None:
    """Write the tables and the report, recording what failed in ``summary.errors`` instead of raising."""
    try:
        summary.tables = write_tables(cells, results, suite.name, suite.banner)
        for t in summary.tables:
            display.event(f"table written to {t}")
    except Exception as e:  # noqa: BLE001 - the cells are done: say what failed, keep going
        summary.errors.append(f"tables: {e}")
    if report is None:
        return
    try:
        summary.report = write_report(cells, results, report, suite.banner)
        if summary.report:
            display.event(f"report written to {summary.report}")
    except Exception as e:  # noqa: BLE001
        summary.errors.append(f"report: {e}")


def _dry_run(jobs: Sequence[CellJob], stream: TextIO) -> None:
    for j in jobs:
        print(f"{j.cell.key}: {j.state}" + (f" ({j.note})" if j.note else ""), file=stream)
        if j.state in ("train", "resume"):
            print("  " + shlex.join(train_command(j.cell, j.run, resume=j.state == "resume", python="python")), file=stream)
        if j.state not in ("done", "conflict"):
            for argv in eval_commands(j.cell, j.run, python="python"):
                print("  " + shlex.join(argv), file=stream)


def _check_options(backend: str, address: str | None, jobs: int | None) -> None:
    if backend not in ("local", "ray"):
        raise SuiteError(f"unknown --backend {backend!r}; use local or ray")
    if address is not None and backend != "ray":
        raise SuiteError(f"--address {address!r} is for --backend ray (an existing Ray cluster); add --backend ray")
    if jobs is not None and jobs < 1:
        raise SuiteError(f"--jobs {jobs}: give a number of CPUs >= 1")


def _check_cells(cells: Sequence[Cell]) -> None:
    """Every ``set`` / ``env_set`` key against the agent's config and the domain's options, before anything runs."""
    from precondrl.experiments.registry import get_domain
    from precondrl.experiments.runs import resolve_cell

    for c in cells:
        dom = get_domain(c.env)
        try:
            _, spec = resolve_cell(dom, c.method)
            spec.config(c.steps, c.seed, dict(c.overrides))
            dom.env_kwargs(dict(c.env_options) or None)
        except (PrecondError, TypeError, ValueError) as e:
            raise SuiteError(f"cell {c.key}: {e}; fix its set / env_set in the suite file") from None


def reproduce(suite: str | Path | Suite, *, env: str | None = None, seeds: int | None = None, backend: str = "local",
              address: str | None = None, jobs: int | None = None, results: str | Path | None = None,
              runs: str | Path | None = None, report: bool = True, dry_run: bool = False,
              display: Display | None = None, poll_s: float = 1.0, stream: TextIO | None = None) -> Summary:
    """Run a suite: every cell to done, then the tables and the report.

    Finished cells are skipped, interrupted ones resumed.

    Args:
        suite: ``quick``, ``paper``, a suite file, or a :class:`Suite`.
        env: only the cells of this env.
        seeds: seeds ``0 .. seeds - 1`` of every row (None: the suite's).
        backend: ``local`` (subprocesses here) or ``ray`` (Ray tasks; see the module docstring on storage).
        address: an existing Ray cluster (``--backend ray`` only); None starts a local instance.
        jobs: CPUs to use (local: cells' ``num_cpus`` at a time; a local Ray instance's ``num_cpus``); default all.
        results: result root (default: the suite's); the report goes to ``RESULTS/report`` when given.
        runs: run root (default: the suite's).
        report: build the report at the end.
        dry_run: print each cell's state and commands to ``stream``; run nothing.
        display: where progress goes (default :func:`make_display` on ``stream``).
        poll_s: seconds between two looks at the cells' progress.
        stream: the output stream (default stdout).

    Returns:
        The :class:`Summary` (also written to ``RUNS/reproduce-<suite>.json``).

    Raises:
        SuiteError: a bad suite, option, or a folder holding another cell.

    Example:
        >>> s = reproduce("quick", env="astoria-taxi", dry_run=True, stream=io.StringIO())  # doctest: +SKIP
    """
    t0 = time.monotonic()
    _check_options(backend, address, jobs)
    s = suite if isinstance(suite, Suite) else load_suite(suite)
    cells = select_cells(s, env, seeds)
    res_root = Path(results if results is not None else s.results)
    run_root = Path(runs if runs is not None else s.runs)
    report_dir = res_root / "report" if results is not None or s.report is None else Path(s.report)
    job_list = plan(cells, run_root, res_root, strict=not dry_run)
    out = stream if stream is not None else sys.stdout
    if dry_run:
        _dry_run(job_list, out)
        return Summary(s.name, [CellOutcome(j.cell.key, "skipped") for j in job_list])
    _check_cells([j.cell for j in job_list if j.state != "done"])
    from precondrl.experiments.backends import make_backend

    shown = display if display is not None else make_display(out)
    summary = Summary(s.name, [])
    try:
        shown.event(f"suite {s.name}: {len(job_list)} cells ({sum(j.state == 'done' for j in job_list)} already done), "
                    f"backend {backend}" + (f"; {s.banner}" if s.banner else ""))
        with make_backend(backend, address=address, jobs=jobs) as runner:
            summary.outcomes = _drive(job_list, runner, shown, poll_s)
        _outputs(s, cells, res_root, report_dir if report else None, summary, shown)
        counts = {k: sum(o.status == k for o in summary.outcomes) for k in ("done", "skipped", "failed")}
        shown.event(f"suite {s.name}: {', '.join(f'{n} {k}' for k, n in counts.items())} in "
                    f"{_clock(time.monotonic() - t0)} ({_clock(sum(o.cpu_s for o in summary.outcomes))} CPU)"
                    + (f"; errors: {'; '.join(summary.errors)}" if summary.errors else ""))
    finally:
        summary.wall_s = round(time.monotonic() - t0, 1)
        if summary.outcomes:
            _manifest(run_root / f"reproduce-{s.name}.json", s, summary, job_list, backend)
        shown.close()
    return summary
