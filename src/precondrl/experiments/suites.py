"""Suite files of ``precondrl reproduce``: their format, their checks and the cells they select.

A **suite** is data: one TOML file per suite under ``benchmarks/suites/`` (``quick.toml``, ``paper.toml``; any
other ``.toml`` path works too). It lists its cells; each ``[[cells]]`` entry is one (env, method) row at one or
more seeds::

    name = "quick"
    banner = "quick suite: small budgets, not the paper's numbers"   # heads its tables and report
    runs = "runs/quick"                  # run directories (checkpoints): RUNS/[GROUP/]ENV/METHOD-sSEED
    results = "runs/quick/results"       # result files: RESULTS/[GROUP/]ENV/ROW-sSEED (ROW: the table's method)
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
    eval_env_set = {}                    # precondrl eval --env-set KEY=VALUE (every evaluation of the cell)
    verifiers = ["sv", "sv_block"]       # a baseline's extra precondrl eval --placement runs
    variants = []                        # evaluation-only variants of the cell's weights (the taxi: ["se_visited"])
    episodes = 100                       # precondrl eval --episodes (default: the domain's)
    num_cpus = 1                         # CPUs the cell needs (Ray's num_cpus; local --jobs slots)
    est_s = 120                          # expected wall seconds on one core (weights the overall ETA)
    group = ""                           # a subfolder of runs/results for a second set of the same cells

A cell's run directory and its result folder are named after the table row it is a seed of, ``ROW-sSEED``
(:attr:`Cell.table_method`: the method, except that the taxi's GoalVIN cells, ``arch = "vin"``, are ``se_vin-sSEED``
and so on, as ``benchmarks/astoria_taxi.sh`` names them), so a suite can hold a GoalVIN and a GNN cell of the same
placement and seed. Reading a suite imports no domain (each domain's agent is named in
:data:`AGENTS`).
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from precondrl.core.errors import PrecondError
from precondrl.experiments.registry import DOMAINS, VISITED_ROWS

__all__ = ["AGENTS", "RATES", "SUITES", "TRAINED", "VARIANTS", "VERIFIERS", "Cell", "Suite", "SuiteError", "load_suite",
           "parse_suite", "select_cells", "suite_path"]

SUITES = ("quick", "paper")
#: what each agent trains (SV on a PPO or SAC baseline is an evaluation of its weights: ``verifiers``)
TRAINED: dict[str, tuple[str, ...]] = {
    "ppo_rnd": ("baseline", "se", "sl", "maskable_ppo"),
    "sac_her": ("baseline", "se", "se_targets", "sl", "sl_targets"),
    "gnn_her": ("sv", "se", "sl"),
}
VERIFIERS: dict[str, tuple[str, ...]] = {"ppo_rnd": ("sv", "sv_block"), "sac_her": ("sv",), "gnn_her": ()}
#: evaluation-only variants of a trained method's own weights (``variants``): agent -> method -> allowed
VARIANTS: dict[str, dict[str, tuple[str, ...]]] = {
    "gnn_her": {row.removesuffix("_visited"): (row,) for row in VISITED_ROWS},
}
#: each domain's agent (as in the registry; kept here so that reading a suite imports no domain)
AGENTS: dict[str, str] = {"minigrid-om-1dlh": "ppo_rnd", "fetch-pick-place": "sac_her", "astoria-taxi": "gnn_her"}
#: rough env steps/s of one training process and seconds of one evaluation, for the ETA of a cell without est_s
RATES: dict[str, tuple[float, float]] = {"minigrid-om-1dlh": (1500.0, 60.0), "fetch-pick-place": (40.0, 60.0),
                                         "astoria-taxi": (300.0, 60.0)}
SUITE_KEYS = frozenset({"name", "description", "banner", "runs", "results", "report", "defaults", "cells"})
CELL_KEYS = frozenset({"env", "method", "seed", "seeds", "steps", "set", "env_set", "eval_env_set", "verifiers", "variants",
                       "episodes", "num_cpus", "est_s", "group"})
DEFAULT_KEYS = CELL_KEYS - {"env", "method", "seed", "seeds", "group"}
RESERVED_SET = frozenset({"seed", "steps", "total_steps", "placement"})  # the cell's own fields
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
        eval_options: ``precondrl eval --env-set`` keys of each of its evaluations (e.g. SV's grounding on a
            baseline trained under the domain's defaults: a BN that only observes does not change its training).
        verifiers: extra evaluations of a baseline's weights (``sv``, ``sv_block``).
        variants: extra evaluations of the cell's own weights as a variant (the taxi's ``se_visited``).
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
    eval_options: Mapping[str, Any] = field(default_factory=dict)
    verifiers: tuple[str, ...] = ()
    variants: tuple[str, ...] = ()
    episodes: int | None = None
    num_cpus: float = 1.0
    est_s: float | None = None
    group: str = ""

    @property
    def name(self) -> str:
        """``ROW-sSEED`` (ROW: :attr:`table_method`), the name of the cell's run directory and result folder."""
        return f"{self.table_method}-s{self.seed}"

    @property
    def key(self) -> str:
        """``[GROUP/]ENV/ROW-sSEED``: the cell's id and where its run directory lives under the run root."""
        return "/".join(p for p in (self.group, self.env, self.name) if p)

    @property
    def table_method(self) -> str:
        """The method of the table row the cell is a seed of, as the tables name it from its ``set`` keys.

        :func:`~precondrl.experiments.tables.run_method` of the cell's ``agent_config``: a taxi cell with
        ``arch = "vin"`` (GoalVIN) is ``sv_vin`` / ``se_vin`` / ``sl_vin``; any other cell is its method.
        """
        from precondrl.experiments.tables import run_method

        return run_method(self.env, self.method, {"agent_config": dict(self.overrides)})

    @property
    def result_key(self) -> str:
        """``[GROUP/]ENV/ROW-sSEED`` (ROW: :attr:`table_method`): where its result files live under the result root."""
        return self.key

    @property
    def row(self) -> tuple[str, str, str]:
        """The table row the cell is a seed of: ``(group, env, table_method)``."""
        return self.group, self.env, self.table_method

    @property
    def placements(self) -> tuple[str, ...]:
        """Every placement the cell is evaluated as (its own first)."""
        return (self.method, *self.verifiers, *self.variants)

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


def _placements(value: Any, key: str, example: str, where: str) -> list[str]:
    """``value`` as a list of placement names (the cell's ``verifiers`` or ``variants``)."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SuiteError(f"{where}: {key} must be a list of placements ({key} = [\"{example}\"]), got {value!r}")
    return value


def _verifiers(value: Any, env: str, method: str, where: str) -> tuple[str, ...]:
    allowed = VERIFIERS[AGENTS[env]]
    value = _placements(value, "verifiers", "sv", where)
    if value and method != "baseline":
        raise SuiteError(f"{where}: verifiers {value!r} on a {method!r} cell; a verifier is evaluated on a baseline's "
                         "weights only: move them to the baseline cell or drop them")
    bad = [v for v in value if v not in allowed]
    if bad:
        raise SuiteError(f"{where}: unknown verifier(s) {bad} for {env}; use {', '.join(allowed) or 'none'}")
    return tuple(value)


def _variants(value: Any, env: str, method: str, where: str) -> tuple[str, ...]:
    allowed = VARIANTS.get(AGENTS[env], {}).get(method, ())
    value = _placements(value, "variants", "se_visited", where)
    bad = [v for v in value if v not in allowed]
    if bad:
        raise SuiteError(f"{where}: unknown variant(s) {bad} of a {method!r} cell on {env}; use {', '.join(allowed) or 'none'}")
    return tuple(value)


def _overrides(value: Any, where: str) -> dict[str, Any]:
    table = _table(value, "set", where)
    bad = sorted(set(table) & RESERVED_SET)
    if bad:
        raise SuiteError(f"{where}: set {', '.join(bad)} is a field of the cell itself: use the cell's seed / steps / "
                         "method instead")
    return table


def _merged(entry: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """The entry over its env's defaults; ``set``, ``env_set`` and ``eval_env_set`` tables are merged key by key."""
    out = {**defaults, **entry}
    for key in ("set", "env_set", "eval_env_set"):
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
                eval_options=_table(e.get("eval_env_set", {}), "eval_env_set", where),
                verifiers=_verifiers(e.get("verifiers", []), env, method, where),
                variants=_variants(e.get("variants", []), env, method, where),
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

    A row (group, env, table method) run at more seeds than the suite lists repeats its highest listed seed's entry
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
