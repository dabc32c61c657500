"""Where ``precondrl reproduce`` runs its cells: subprocesses on this machine, or Ray tasks.

Both run :func:`precondrl.experiments.reproduce.run_cell` on a :class:`~precondrl.experiments.reproduce.CellJob`
and hand back its :class:`~precondrl.experiments.reproduce.CellOutcome`; the cell's files are its result, so
both backends write the same files. A backend is a context manager with four calls the driver makes:
``can_start(num_cpus)``, ``submit(job)``, ``wait(timeout_s) -> outcomes`` and ``busy()``; ``stop()`` ends the
running cells (they resume on the next run).

Ray (the ``ray`` extra, imported only here and only for ``--backend ray``): each cell is a task declaring the
cell's ``num_cpus``; ``max_retries`` is 2, which is safe because a cell resumes from its files. Without an
address a local instance is started with ``num_cpus = jobs or os.cpu_count()`` and no dashboard; with one the
driver joins that cluster, whose workers must see the run and result folders at the same paths (shared
storage: see :mod:`precondrl.experiments.reproduce`). A Ray session already initialised in this process (a
test's fixture) is used as it is and left running.
"""

from __future__ import annotations

import os
import queue
import threading
from types import TracebackType
from typing import Any

from precondrl.core.errors import PrecondError
from precondrl.experiments.reproduce import CellJob, CellOutcome, run_cell, stop_cells

__all__ = ["LocalBackend", "RayBackend", "make_backend"]


class LocalBackend:
    """Cells as threads here, each running its steps as subprocesses; at most ``jobs`` CPUs' worth at a time.

    Example:
        >>> with LocalBackend(jobs=2) as b:
        ...     b.can_start(1.0)
        True
    """

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = float(jobs or os.cpu_count() or 1)
        self.used = 0.0
        self.running: dict[str, float] = {}
        self.done: queue.Queue[CellOutcome] = queue.Queue()

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None) -> None:
        if kind is not None:
            self.stop()

    def can_start(self, num_cpus: float) -> bool:
        """Whether a cell needing ``num_cpus`` fits now (a cell larger than ``jobs`` runs alone)."""
        return self.used + num_cpus <= self.jobs or not self.running

    def submit(self, job: CellJob) -> None:
        """Start the cell in a thread."""
        self.running[job.cell.key] = job.cell.num_cpus
        self.used += job.cell.num_cpus

        def work() -> None:
            try:
                outcome = run_cell(job)
            except Exception as e:  # noqa: BLE001 - reported as the cell's failure, never lost in a thread
                outcome = CellOutcome(job.cell.key, "failed", error=f"{type(e).__name__}: {e}")
            self.done.put(outcome)

        threading.Thread(target=work, name=f"cell {job.cell.key}", daemon=True).start()

    def wait(self, timeout_s: float) -> list[CellOutcome]:
        """The cells that ended within ``timeout_s`` (none if none did)."""
        out = []
        try:
            out.append(self.done.get(timeout=timeout_s))
            while True:
                out.append(self.done.get_nowait())
        except queue.Empty:
            pass
        for o in out:
            self.used -= self.running.pop(o.key, 0.0)
        return out

    def busy(self) -> bool:
        """Whether a cell is still running."""
        return bool(self.running)

    def stop(self) -> None:
        """Terminate the running cells' subprocesses (each resumes on the next run)."""
        stop_cells()


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise PrecondError("--backend ray needs Ray: pip install -e '.[ray]' (or pip install 'ray==2.60.*'), "
                           "or use --backend local") from None
    return ray


class RayBackend:
    """Cells as Ray tasks (``num_cpus`` each), on a local instance or on the cluster at ``address``.

    Example:
        >>> with RayBackend(jobs=2) as b:  # doctest: +SKIP
        ...     b.submit(job)
    """

    def __init__(self, address: str | None = None, jobs: int | None = None) -> None:
        self.ray = _ray()
        self.owned = not self.ray.is_initialized()
        if self.owned:
            if address is not None:  # an existing cluster: its resources are its own
                self.ray.init(address=address)
            else:
                self.ray.init(num_cpus=jobs or os.cpu_count() or 1, include_dashboard=False)
        self.task = self.ray.remote(max_retries=2)(run_cell)
        self.refs: dict[Any, str] = {}

    def __enter__(self) -> RayBackend:
        return self

    def __exit__(self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None) -> None:
        if kind is not None:
            self.stop()
        if self.owned:
            self.ray.shutdown()

    def can_start(self, num_cpus: float) -> bool:
        """Always: Ray queues a task until a node has its CPUs."""
        return True

    def submit(self, job: CellJob) -> None:
        """Send the cell as a task that needs its ``num_cpus``."""
        ref = self.task.options(num_cpus=job.cell.num_cpus, name=f"cell {job.cell.key}").remote(job)
        self.refs[ref] = job.cell.key

    def wait(self, timeout_s: float) -> list[CellOutcome]:
        """The tasks that ended within ``timeout_s``; a task that raised (a lost worker) is a failed cell."""
        if not self.refs:
            return []
        ready, _ = self.ray.wait(list(self.refs), num_returns=len(self.refs), timeout=timeout_s)
        out = []
        for ref in ready:
            key = self.refs.pop(ref)
            try:
                out.append(self.ray.get(ref))
            except Exception as e:  # noqa: BLE001 - RayTaskError, WorkerCrashedError, ...
                out.append(CellOutcome(key, "failed", error=f"{type(e).__name__}: {e}"))
        return out

    def busy(self) -> bool:
        """Whether a task is still pending or running."""
        return bool(self.refs)

    def stop(self) -> None:
        """Cancel the pending and running tasks (a running cell's subprocess is terminated; it resumes later)."""
        for ref in list(self.refs):
            try:
                self.ray.cancel(ref)
            except Exception:  # noqa: BLE001, S110 - already finished or gone
                pass
        self.refs.clear()


def make_backend(name: str, *, address: str | None = None, jobs: int | None = None) -> LocalBackend | RayBackend:
    """The backend called ``name`` (``local`` or ``ray``).

    Raises:
        PrecondError: an unknown name, or ``ray`` without Ray installed.

    Example:
        >>> type(make_backend("local", jobs=1)).__name__
        'LocalBackend'
    """
    if name == "local":
        return LocalBackend(jobs)
    if name == "ray":
        return RayBackend(address, jobs)
    raise PrecondError(f"unknown backend {name!r}; use local or ray")
