"""The plan of a ``precondrl reproduce``: each cell's commands, its state from its files, and its job.

A cell's state is read from its run directory (``RUNS/KEY``) and its result folder (``RESULTS/RESULT_KEY``, named
after its table row: :attr:`~precondrl.experiments.suites.Cell.result_key`): ``done``, ``copy``, ``evaluate``,
``resume`` or ``train`` (:func:`cell_state`); its progress is read from the same files (:func:`cell_progress`),
which works for any backend whose files the driver sees.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from precondrl.experiments.suites import Cell, SuiteError

__all__ = ["TRAIN_SHARE", "CellJob", "CellOutcome", "cell_progress", "cell_state", "eval_commands", "plan",
           "train_command", "trained_steps"]

TRAIN_SHARE = 0.85  # of a cell's progress bar; its evaluations fill the rest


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
        if cell.eval_options:
            argv += ["--env-set", *_pairs(cell.eval_options)]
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


def is_finished(folder: Path) -> bool:
    """Whether ``folder``'s ``meta.json`` says its training finished."""
    meta = _json(folder / "meta.json")
    return bool(meta and meta.get("finished"))


def is_evaluated(folder: Path, placement: str) -> bool:
    """Whether ``folder`` holds a complete ``eval_<placement>.json``."""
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
    if is_finished(dest) and all(is_evaluated(dest, p) for p in cell.placements):
        _check_config(cell, dest)
        return "done"
    _check_config(cell, run)
    if is_finished(run):
        return "copy" if all(is_evaluated(run, p) for p in cell.placements) else "evaluate"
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
    if is_finished(dest) and all(is_evaluated(dest, p) for p in cell.placements):
        return 1.0, "done"
    if not is_finished(run):
        steps = min(trained_steps(run), cell.steps)
        return TRAIN_SHARE * steps / cell.steps, f"training {_short(steps)}/{_short(cell.steps)}"
    done = sum(is_evaluated(run, p) for p in cell.placements)
    if done == len(cell.placements):
        return 0.99, "copying results"
    todo = next(p for p in cell.placements if not is_evaluated(run, p))
    share = (1 - TRAIN_SHARE) * done / len(cell.placements)
    return TRAIN_SHARE + share, f"evaluating {todo} ({done + 1}/{len(cell.placements)})"


def _short(n: float) -> str:
    if n >= 1e6:
        return f"{n / 1e6:.3g}M"
    return f"{n / 1e3:.3g}k" if n >= 1e3 else str(int(n))

# --------------------------------------------------------------------------- jobs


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

def plan(cells: Iterable[Cell], runs: str | Path, results: str | Path, strict: bool = True) -> list[CellJob]:
    """Each cell's job: its absolute folders (``RUNS/KEY``, ``RESULTS/RESULT_KEY``) and its :func:`cell_state`.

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
        run, dest = runs_root / c.key, res_root / c.result_key
        try:
            jobs.append(CellJob(c, str(run), str(dest), cell_state(c, run, dest)))
        except SuiteError as e:
            if strict:
                raise
            jobs.append(CellJob(c, str(run), str(dest), "conflict", str(e)))
    return jobs
