"""The progress display of ``precondrl reproduce``: every running cell's share done and the overall ETA.

:class:`Tracker` reads each cell's progress from its files (:func:`~precondrl.experiments.cell_plan.cell_progress`);
a :class:`Display` shows it: :class:`RichDisplay` (live bars on a terminal) or :class:`PlainDisplay` (timestamped
lines, for logs and pipes), chosen by :func:`make_display`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TextIO

from precondrl.experiments.cell_plan import CellJob, CellOutcome, cell_progress

__all__ = ["Display", "PlainDisplay", "RichDisplay", "Snapshot", "Tracker", "clock", "make_display"]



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
        >>> from precondrl.experiments.cell_plan import plan
        >>> from precondrl.experiments.suites import Cell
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


def clock(seconds: float | None) -> str:
    """``H:MM:SS`` of ``seconds`` (``--:--:--`` when unknown)."""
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
                   + (f", {snap.failed} failed" if snap.failed else "") + f"), ETA {clock(snap.eta_s)}"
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
