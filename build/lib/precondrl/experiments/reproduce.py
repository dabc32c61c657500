"""``precondrl reproduce``: train, evaluate and tabulate a whole suite of cells, locally or on a Ray cluster.

A **suite** is a TOML file (``benchmarks/suites/quick.toml``, ``paper.toml``, or any ``.toml`` path) listing its
cells, one (env, method) row at one or more seeds each; :mod:`precondrl.experiments.suites` describes the format and
reads it. :mod:`~precondrl.experiments.cell_plan` plans each cell from its files,
:mod:`~precondrl.experiments.backends` runs the cells, :mod:`~precondrl.experiments.progress` shows their progress
and :mod:`~precondrl.experiments.suite_outputs` writes the tables, the report and the manifest; this module runs one
cell (:func:`run_cell`) and drives a suite (:func:`reproduce`). Every name of those modules that a caller uses is
importable from here.

A **cell** is one (env, method, seed): it is trained with ``python -m precondrl.cli train`` (resumed with
``--resume`` when its run directory has a ``config.json`` but no finished ``meta.json``, skipped when finished),
evaluated with ``precondrl eval`` (a baseline also under each verifier; an evaluation already written is not
redone), and its result files (``config.json``, ``meta.json``, ``eval_*.json``, ``metrics.jsonl``, gzipped
``trace_*.jsonl``) are copied to ``RESULTS/[GROUP/]ENV/ROW-sSEED/`` (ROW: the table's method of the cell,
:attr:`~precondrl.experiments.suites.Cell.table_method`) as ``benchmarks/cells.sh`` does. A cell whose result
folder is complete is skipped. Each step is its own subprocess (``OMP_NUM_THREADS`` = the cell's ``num_cpus``
unless set, as Ray does for a task; its output goes to ``reproduce.log`` in the run directory), so a cell killed
at any point (Ctrl-C, a lost machine) resumes from its checkpoint on the next ``precondrl reproduce``; a failed
cell is reported and the others go on. At the end the tables (``precondrl table ENV`` as ``table.txt`` and
``table.json``) are written beside the cells and ``precondrl report`` builds the report; a suite's ``banner``
heads both. ``RUNS/reproduce-SUITE.json`` records every cell's outcome, wall clock and CPU seconds.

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
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from precondrl.core.errors import PrecondError
from precondrl.experiments.cell_plan import (
    TRAIN_SHARE,
    CellJob,
    CellOutcome,
    cell_progress,
    cell_state,
    eval_commands,
    is_evaluated,
    is_finished,
    plan,
    train_command,
    trained_steps,
)
from precondrl.experiments.cell_plan import _mismatch as _mismatch
from precondrl.experiments.cell_plan import _same as _same
from precondrl.experiments.progress import Display, PlainDisplay, RichDisplay, Snapshot, Tracker, clock, make_display
from precondrl.experiments.suite_outputs import Summary, write_manifest, write_report, write_tables
from precondrl.experiments.suite_outputs import _banner_report as _banner_report
from precondrl.experiments.suites import (
    AGENTS,
    CELL_KEYS,
    DEFAULT_KEYS,
    RATES,
    RESERVED_SET,
    SUITE_KEYS,
    SUITES,
    TRAINED,
    VERIFIERS,
    Cell,
    Suite,
    SuiteError,
    load_suite,
    parse_suite,
    select_cells,
    suite_path,
)

__all__ = ["AGENTS", "CELL_KEYS", "DEFAULT_KEYS", "LOG_NAME", "RATES", "RESERVED_SET", "SUITES", "SUITE_KEYS",
           "TRAINED", "TRAIN_SHARE", "VERIFIERS", "Cell", "CellFailed", "CellJob", "CellOutcome", "Display",
           "PlainDisplay", "RichDisplay", "Snapshot", "Suite", "SuiteError", "Summary", "Tracker", "cell_progress",
           "cell_state", "copy_results", "eval_commands", "load_suite", "make_display", "parse_suite", "plan",
           "reproduce", "run_cell", "select_cells", "stop_cells", "suite_path", "train_command", "trained_steps",
           "write_report", "write_tables"]

LOG_NAME = "reproduce.log"  # each cell's subprocess output, in its run directory


# --------------------------------------------------------------------------- running one cell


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
        if not is_finished(run):
            cpu += _call(train_command(cell, run, resume=(run / "config.json").exists()), log, env)
        todo = [p for p in cell.placements if not is_evaluated(run, p)]
        for argv in eval_commands(cell, run, placements=todo):
            cpu += _call(argv, log, env)
        copy_results(run, dest)
    except (PrecondError, OSError) as e:
        cpu += getattr(e, "cpu_s", 0.0)
        return CellOutcome(cell.key, "failed", round(time.monotonic() - t0, 1), str(e), str(log), round(cpu, 1))
    return CellOutcome(cell.key, "done", round(time.monotonic() - t0, 1), log=str(log), cpu_s=round(cpu, 1))

# --------------------------------------------------------------------------- the driver


def _drive(jobs: Sequence[CellJob], backend: Any, display: Display, poll_s: float) -> list[CellOutcome]:
    """Feed the backend its jobs as CPUs free up, report progress until every job has ended."""
    tracker = Tracker(jobs)
    # the longest cells first (by their expected seconds), so the CPUs finish together: the short cells fill the gaps
    pending = sorted(tracker.jobs, key=lambda j: -j.cell.weight)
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
                display.event(f"{o.key}: {o.status} in {clock(o.wall_s)} ({clock(o.cpu_s)} CPU)"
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
    """Every ``set`` / ``env_set`` / ``eval_env_set`` key against the agent's config and the domain's options, before anything runs."""
    from precondrl.experiments.registry import get_domain
    from precondrl.experiments.runs import resolve_cell

    for c in cells:
        dom = get_domain(c.env)
        try:
            _, spec = resolve_cell(dom, c.method)
            spec.config(c.steps, c.seed, dict(c.overrides))
            dom.env_kwargs(dict(c.env_options) or None)
            dom.env_kwargs({**c.env_options, **c.eval_options} or None)  # what its evaluations run with
        except (PrecondError, TypeError, ValueError) as e:
            raise SuiteError(f"cell {c.key}: {e}; fix its set / env_set / eval_env_set in the suite file") from None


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
                    f"{clock(time.monotonic() - t0)} ({clock(sum(o.cpu_s for o in summary.outcomes))} CPU)"
                    + (f"; errors: {'; '.join(summary.errors)}" if summary.errors else ""))
    finally:
        summary.wall_s = round(time.monotonic() - t0, 1)
        if summary.outcomes:
            write_manifest(run_root / f"reproduce-{s.name}.json", s, summary, job_list, backend)
        shown.close()
    return summary
