"""``precondrl report``: the results of every domain as one self-contained HTML page and Markdown.

The page (``index.html``, every image embedded as a ``data:`` URI, no external resource) and
``report.md`` (images beside it in ``img/``) hold, for each domain read:

* the paper's table rebuilt from the result files, beside the paper's numbers, every row with
  its interquartile mean and 95 % stratified bootstrap interval over runs (rliable);
* the statistics against the baseline: probability of improvement with its interval and
  performance profiles (run-score distributions) of the SV, SE and SL rows;
* learning curves (success vs env steps per placement: mean over runs and a 95 % bootstrap band);
* the domain's precondition BN, drawn from the code;
* the traceability summary: per placement and structural rule, the fired, auto-fired, blocked,
  illegal and ambiguous events of the final evaluations' traces, each trace re-checked by
  :func:`precondrl.core.audit.audit_trace`;
* the provenance of every cell (method x seed): run folder, training commit(s), CPU, package
  versions, from the run's ``meta.json``.

The report only reads result files: it never trains or evaluates. Which folders it read is
stated at the top of the page; :data:`CANONICAL_RESULTS` names the current ones. The result files are read by
:mod:`~precondrl.experiments.report_data`, the tables built by :mod:`~precondrl.experiments.report_sections`, the
figures by :mod:`~precondrl.experiments.report_figures`, and the page and Markdown rendered by
:mod:`~precondrl.experiments.report_render`; this module reads the options and assembles the report.
"""

from __future__ import annotations

import subprocess
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from precondrl.core.errors import PrecondError
from precondrl.experiments import stats
from precondrl.experiments.registry import DOMAINS
from precondrl.experiments.report_data import report_cells, shown_path
from precondrl.experiments.report_figures import bn_blocks, curve_blocks, stats_blocks
from precondrl.experiments.report_render import Block, Heading, Image, Para, render_html, render_markdown, slug
from precondrl.experiments.report_sections import TRACE_KINDS, provenance_blocks, table_blocks, trace_blocks
from precondrl.experiments.tables import collect_rows

__all__ = ["CANONICAL_RESULTS", "TRACE_KINDS", "ReportError", "build_report", "resolve_results"]

#: the result folders the current numbers come from: every domain's cells are ``benchmarks/results/<env_id>/
#: <method>-s<seed>/``, the cells ``precondrl table ENV`` reads by default (benchmarks/README.md)
CANONICAL_RESULTS: dict[str, str] = dict.fromkeys(("minigrid-om-1dlh", "fetch-pick-place", "astoria-taxi"),
                                                  "benchmarks/results")


class ReportError(PrecondError, ValueError):
    """The report cannot be built from what it was given (a missing folder, a bad ENV=DIR)."""


# --------------------------------------------------------------------------- inputs


def resolve_results(specs: Sequence[str] | None) -> dict[str, Path]:
    """``{env_id: results folder}`` from ``--results`` values.

    Args:
        specs: none (the :data:`CANONICAL_RESULTS`), ``DIR`` (every domain from ``DIR/<env_id>``)
            and/or ``ENV=DIR`` (that domain from ``DIR/<env_id>``; later values win).

    Raises:
        ReportError: an unknown ENV, or a folder that does not exist.
    """
    out = {env: Path(d) for env, d in CANONICAL_RESULTS.items()}
    for spec in specs or ():
        env, sep, given = spec.partition("=")
        if not sep:
            out = dict.fromkeys(DOMAINS, Path(spec))
            continue
        if env not in DOMAINS:
            raise ReportError(f"--results {spec!r}: unknown ENV {env!r}; use ENV=DIR with ENV one of {', '.join(DOMAINS)}")
        out[env] = Path(given)
    for env, path in out.items():
        if not path.is_dir():
            raise ReportError(f"results folder {str(path)!r} (for {env}) does not exist; pass --results DIR or "
                              f"--results {env}=DIR with a folder holding {env}/<run>/eval_*.json")
    return out

# --------------------------------------------------------------------------- assembly


def _git(*args: str) -> str | None:
    try:
        res = subprocess.run(["git", *args], cwd=Path(__file__).resolve().parent, capture_output=True, text=True,
                             timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def _header_blocks(results: Mapping[str, Path], present: list[str], reps: int, seed: int) -> list[Block]:
    commit = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    where = "unknown commit (not a git checkout)" if commit is None else f"commit `{commit[:12]}`" + (
        " with uncommitted changes in the working tree" if dirty else "")
    tools = ", ".join(f"{n} {_version(n)}" for n in ("precondrl", "rliable", "numpy", "matplotlib"))
    folders = "; ".join(f"{env}: `{shown_path(results[env] / env)}`" + ("" if env in present else " (no results)")
                        for env in results)
    return [
        Para(f"Built by `precondrl report` from the result files only (nothing is trained or evaluated) at {where}, "
              f"with {tools}. Folders read: {folders}."),
        Para(f"Statistics: IQM = interquartile (25 % trimmed) mean over runs, 95 % stratified bootstrap percentile "
              f"intervals ({reps} replications, seed {seed}: the same files give the same intervals) from rliable "
              "(Agarwal et al., 2021). Runs are seeds; most cells have n = 3, where the IQM trims nothing (it equals "
              "the mean) and an interval is spanned by at most 10 distinct resamples, so read them with their n."),
    ]


def build_report(results: Mapping[str, str | Path] | None = None, out: str | Path = "benchmarks/report", *,
                 reps: int = stats.DEFAULT_REPS, seed: int = stats.DEFAULT_SEED) -> tuple[Path, Path]:
    """Write ``index.html`` (self-contained) and ``report.md`` (+ ``img/``) into ``out``.

    Args:
        results: ``{env_id: results folder}`` (the folder holds ``<env_id>/<run>/eval_*.json``);
            default :data:`CANONICAL_RESULTS`. Domains left out are not reported.
        out: output folder (created).
        reps: bootstrap replications of every interval.
        seed: bootstrap seed.

    Returns:
        The paths of ``index.html`` and ``report.md``.

    Raises:
        ReportError: an unknown ENV id, a missing folder, or no results for any domain.
    """
    folders = {env: Path(d) for env, d in (CANONICAL_RESULTS if results is None else results).items()}
    for env, d in folders.items():
        if env not in DOMAINS:
            raise ReportError(f"unknown ENV {env!r} in the results map; ENV ids are {', '.join(DOMAINS)}")
        if not d.is_dir():
            raise ReportError(f"results folder {str(d)!r} (for {env}) does not exist; pass an existing folder")
    cells = {env: report_cells(env, d) for env, d in folders.items()}
    present = [env for env in folders if cells[env]]
    if not present:
        raise ReportError("no eval_<placement>.json for any domain under " + ", ".join(
            f"{shown_path(d / env)}" for env, d in folders.items()) + "; train and evaluate first (precondrl train / eval), "
            "or pass --results DIR")
    rows = {env: collect_rows(env, folders[env], reps=reps, seed=seed) for env in present}
    absent = [env for env in folders if env not in present]

    def section(title: str, per_domain: Any) -> list[Block]:
        blocks: list[Block] = [Heading(2, title, slug(title))]
        for env in present:
            blocks.append(Heading(3, f"{title}: {env}", slug(f"{title}-{env}")))
            blocks += per_domain(env)
        blocks += [Para(f"{env}: no results under `{shown_path(folders[env] / env)}`.") for env in absent]
        return blocks

    blocks = _header_blocks(folders, present, reps, seed)
    blocks += section("Tables beside the paper", lambda env: table_blocks(env, rows[env]))
    blocks += section("Statistics against the baseline", lambda env: stats_blocks(env, rows[env], reps, seed))
    blocks += section("Learning curves", lambda env: curve_blocks(env, folders[env], reps, seed))
    blocks += section("Precondition BNs", bn_blocks)
    blocks += section("Traceability", lambda env: trace_blocks(env, cells[env]))
    blocks += section("Provenance", lambda env: provenance_blocks(env, cells[env]))

    title = "precondrl: results report (SV, SE, SL beside the paper)"
    out_dir = Path(out)
    img = out_dir / "img"
    img.mkdir(parents=True, exist_ok=True)
    names = {f"{b.name}.png" for b in blocks if isinstance(b, Image)}
    for old in img.glob("*.png"):  # images of domains no longer reported
        if old.name not in names:
            old.unlink()
    for b in blocks:
        if isinstance(b, Image):
            (img / f"{b.name}.png").write_bytes(b.png)
    page, md = out_dir / "index.html", out_dir / "report.md"
    page.write_text(render_html(title, blocks), encoding="utf-8")
    md.write_text(render_markdown(title, blocks), encoding="utf-8")
    return page, md
