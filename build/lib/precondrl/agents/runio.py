"""Run-directory file helpers shared by the agents: atomic checkpoint writes, metric rows on resume.

A run may be killed at any instruction (SIGKILL, OOM, power): nothing here ever leaves half a file
where a reader looks. :func:`atomic_write` writes one file beside its target and moves it over in
one step; :class:`CheckpointFiles` does that for several files that make one checkpoint together
(a model and its replay buffer): all are written first, then a journal naming them is written
atomically, then they are moved, so a checkpoint is either wholly the old one or, once the journal
exists, wholly the new one (:func:`recover_checkpoint` finishes the moves on the next start).

Metric rows: the agents log rows with short names (``sps``, ``pg_loss``, ``success_eval``); the
files and TensorBoard hold them namespaced CleanRL-style (``time/sps``, ``losses/pg_loss``,
``charts/success_eval``), written by :func:`write_metrics_row`. :func:`metric_key` maps a short
name to its namespaced one and :func:`metric_rows` reads a file with namespaced keys, so a reader
takes the flat rows of older files and new rows alike (``docs/metrics.md`` lists every key).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from precondrl.core.errors import CheckpointError, PrecondError

__all__ = ["JOURNAL", "STEP_KEYS", "CheckpointFiles", "MetricKeyError", "atomic_write", "checkpoint_error", "dump_state",
           "load_state", "metric_key", "metric_rows", "namespaced_row", "read_metrics", "recover_checkpoint", "truncate_metrics",
           "write_metrics_row"]

JOURNAL = "checkpoint.commit.json"  # the file moves of a checkpoint that is being committed


def _tmp(path: Path) -> Path:
    # the suffix is kept, so writers that add or expect one (SB3's ``.zip``, ``.pkl``) still do
    return path.with_name(f"{path.stem}.tmp{path.suffix}")


def _fsync(path: Path) -> None:
    """Flush ``path`` (a file, or a directory's entries) to the disk; a no-op where the OS cannot."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` to a sibling temporary file, flush it, then move it over ``path``.

    An interruption never leaves half a file (a leftover temporary file is overwritten next time).
    """
    tmp = _tmp(path)
    write(tmp)
    _fsync(tmp)
    os.replace(tmp, path)
    _fsync(path.parent)


class CheckpointFiles:
    """Several files committed as one checkpoint.

    Example:
        >>> files = CheckpointFiles(run)  # doctest: +SKIP
        >>> files.write(run / "checkpoint.zip", model.save)  # doctest: +SKIP
        >>> files.write(run / "replay_buffer.pkl", model.save_replay_buffer)  # doctest: +SKIP
        >>> files.commit()  # doctest: +SKIP
    """

    def __init__(self, run: Path) -> None:
        self.run = Path(run)
        self._moves: list[tuple[str, str]] = []
        self._removals: list[str] = []

    def write(self, path: Path, write: Callable[[Path], object]) -> None:
        """Stage ``path``: ``write(tmp)`` now, the move at :meth:`commit`."""
        path = Path(path)
        if path.parent.resolve() != self.run.resolve():
            raise CheckpointError(f"{str(path)!r} is not in the run directory {str(self.run)!r}: a checkpoint's "
                                  "files are committed together, in one directory")
        tmp = _tmp(path)
        write(tmp)
        _fsync(tmp)
        self._moves.append((tmp.name, path.name))

    def remove(self, path: Path) -> None:
        """Delete ``path`` (if it is there) at :meth:`commit`: it is no part of the new checkpoint."""
        self._removals.append(Path(path).name)

    def commit(self) -> None:
        """Make the staged files the checkpoint, all of them or (interrupted before the journal) none."""
        _fsync(self.run)
        journal = self.run / JOURNAL
        atomic_write(journal, lambda tmp: tmp.write_text(json.dumps({"moves": self._moves,
                                                                      "removals": self._removals})))
        _apply(self.run, self._moves, self._removals)
        journal.unlink()
        self._moves, self._removals = [], []


def _apply(run: Path, moves: list[Any], removals: list[Any]) -> None:
    for tmp, final in moves:
        if (run / tmp).exists():  # else it was moved already, before an interruption
            os.replace(run / tmp, run / final)
    for name in removals:
        (run / name).unlink(missing_ok=True)
    _fsync(run)


def recover_checkpoint(run: Path) -> None:
    """Finish a :meth:`CheckpointFiles.commit` that was interrupted after its journal was written.

    Raises:
        CheckpointError: the journal is unreadable (it is written atomically, so only by hand).
    """
    journal = Path(run) / JOURNAL
    if not journal.exists():
        return
    try:
        entry = json.loads(journal.read_text())
        moves, removals = entry["moves"], entry["removals"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise CheckpointError(f"checkpoint journal {str(journal)!r} is unreadable ({e}); it lists the files of an "
                              "interrupted checkpoint: delete it to resume from the previous checkpoint") from e
    _apply(Path(run), moves, removals)
    journal.unlink()


def checkpoint_error(path: Path, err: BaseException, what: str = "checkpoint") -> CheckpointError:
    """The error for a ``what`` at ``path`` that cannot be read: which file, why, and what to do."""
    return CheckpointError(
        f"{what} {str(path)!r} cannot be read: it is truncated, corrupt or from another config or version "
        f"({type(err).__name__}: {err}). Restore it from a snapshot of the run (benchmarks/restore_runs.sh), or "
        f"delete the run directory {str(path.parent)!r} and train again without --resume")


def _metric_lines(path: Path) -> list[tuple[str, dict[str, Any]]]:
    out = []
    for line in path.read_text().splitlines() if path.exists() else []:
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:  # a torn line: the run was killed while writing it
            continue
        if isinstance(row, dict):
            out.append((line, row))
    return out


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``metrics.jsonl``; a torn line (the run was killed while writing it) is skipped."""
    return [row for _, row in _metric_lines(path)]


def truncate_metrics(path: Path, global_step: int, key: str = "global_step") -> None:
    """Drop metric rows logged after the checkpoint a run resumes from (they will be trained again).

    A torn last line goes too; the file is rewritten atomically, so a second interruption loses nothing.
    """
    if not path.exists():
        return
    keep = [line for line, row in _metric_lines(path) if row.get(key, 0) <= global_step]
    atomic_write(path, lambda tmp: tmp.write_text("".join(line + "\n" for line in keep)))


#: keys a row holds as they are: the step and update counters (``global_step``; the taxi trainer's ``env_steps``)
STEP_KEYS = frozenset({"global_step", "env_steps", "update", "updates"})

#: the namespace of each short metric name: ``charts/`` what a learning curve plots, ``losses/`` losses and
#: optimiser statistics, ``time/`` throughput and wall-clock
_NAMESPACES: dict[str, str] = {
    **dict.fromkeys(("episodes", "success_recent", "return_recent", "intrinsic_reward", "train_success", "epsilon"),
                    "charts"),
    **dict.fromkeys(("pg_loss", "v_loss", "entropy", "rnd_loss", "sl_loss", "clipfrac", "loss"), "losses"),
    **dict.fromkeys(("sps", "rollout_s", "update_s", "eval_s", "wall_s"), "time"),
}
#: short names by prefix: ``success_eval_<placement>[_raw]``, ``trace_counts_<placement>``, ``per_episode_<kind>``
_CHART_PREFIXES = ("success_eval", "trace_counts", "per_episode_")


class MetricKeyError(PrecondError, ValueError):
    """A metric row holds a short name with no namespace (add it to ``runio._NAMESPACES`` and docs/metrics.md)."""


def metric_key(name: str) -> str:
    """The namespaced key of a metric: ``"sps"`` -> ``"time/sps"``; a namespaced key or a step key as it is.

    Raises:
        MetricKeyError: ``name`` is a short name with no namespace.

    Example:
        >>> metric_key("success_eval_sv"), metric_key("losses/pg_loss"), metric_key("global_step")
        ('charts/success_eval_sv', 'losses/pg_loss', 'global_step')
    """
    if "/" in name or name in STEP_KEYS:
        return name
    space = _NAMESPACES.get(name) or ("charts" if name.startswith(_CHART_PREFIXES) else None)
    if space is None:
        raise MetricKeyError(f"metric {name!r} has no namespace: name it 'charts/...', 'losses/...' or 'time/...', "
                             "or add it to precondrl.agents.runio._NAMESPACES (and to docs/metrics.md)")
    return f"{space}/{name}"


def namespaced_row(row: dict[str, Any], *, strict: bool = True) -> dict[str, Any]:
    """``row`` with every key namespaced (:func:`metric_key`): a flat row of an older file reads as a new one.

    ``strict=False`` (reading) keeps a short name with no namespace as it is instead of raising.

    Example:
        >>> namespaced_row({"global_step": 256, "success_recent": 0.5, "time/sps": 900.0})
        {'global_step': 256, 'charts/success_recent': 0.5, 'time/sps': 900.0}
    """
    if strict:
        return {metric_key(k): v for k, v in row.items()}
    out = {}
    for k, v in row.items():
        try:
            out[metric_key(k)] = v
        except MetricKeyError:
            out[k] = v
    return out


def metric_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``metrics.jsonl`` with namespaced keys, whichever form the file holds (torn lines skipped).

    The reader of every metric file: the flat keys of files written before the namespaces
    (``success_eval``) read as ``charts/success_eval``, and so on.
    """
    return [namespaced_row(row, strict=False) for row in read_metrics(path)]


def write_metrics_row(row: dict[str, Any], fh: Any = None, writer: Any = None) -> dict[str, Any]:
    """Write one row, namespaced, to ``metrics.jsonl`` (the open file ``fh``) and TensorBoard (``writer``).

    TensorBoard gets the row's numbers (NaN left out) at its step (``global_step``, else ``env_steps``).
    Either target may be None. Returns the namespaced row.
    """
    out = namespaced_row(row)
    if fh is not None:
        fh.write(json.dumps(out) + "\n")
        fh.flush()
    if writer is not None:
        step = out.get("global_step", out.get("env_steps"))
        for k, v in out.items():
            if isinstance(v, int | float) and v == v:
                writer.add_scalar(k, v, step)
    return out


def dump_state(obj: Any, what: str) -> bytes | None:
    """``obj`` (envs mid-episode, closures included) as bytes for a checkpoint.

    Returns None with a warning when it cannot be pickled (a resume then restarts what ``what``
    names instead of continuing it).
    """
    import pickle
    import warnings

    try:
        import cloudpickle  # gymnasium's own dependency: pickles the lambdas inside a BN by value

        return bytes(cloudpickle.dumps(obj))
    except ImportError:
        pass
    except Exception as e:  # noqa: BLE001
        warnings.warn(f"{what} cannot be saved in the checkpoint ({type(e).__name__}: {e}); a resume from it "
                      "restarts them, so it is not the uninterrupted run", stacklevel=3)
        return None
    try:
        return pickle.dumps(obj)
    except Exception as e:  # noqa: BLE001
        warnings.warn(f"{what} cannot be saved in the checkpoint ({type(e).__name__}: {e}); a resume from it "
                      "restarts them, so it is not the uninterrupted run", stacklevel=3)
        return None


def load_state(blob: bytes | None, what: str) -> Any:
    """What :func:`dump_state` saved, or None (with a warning) when it cannot be rebuilt under this code."""
    import pickle
    import warnings

    if blob is None:
        return None
    try:
        return pickle.loads(blob)  # noqa: S301 (our own checkpoint)
    except Exception as e:  # noqa: BLE001
        warnings.warn(f"{what} saved in the checkpoint cannot be rebuilt under this code ({type(e).__name__}: {e}); "
                      "the resume restarts them, so it is not the uninterrupted run", stacklevel=3)
        return None
