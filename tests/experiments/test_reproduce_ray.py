"""``precondrl reproduce --backend ray``: a tiny suite on a local Ray instance writes the local backend's files.

Two cells of a few hundred env steps (a MiniGrid baseline with its SV evaluation, a taxi SE cell on the zone-7
graph), run once by each backend from scratch with the same seeds. Compared: the file list of every result
folder; ``config.json`` whole; every ``eval_*.json`` but ``wall_s`` and the taxi's ``eval_wall_s``; every
``metrics.jsonl`` row but its wall-clock columns (``time/sps``, ``time/rollout_s``, ``time/update_s``,
``time/wall_s``, ``time/eval_s``); the gzipped traces byte for byte; ``meta.json``'s ``finished`` and each
session's commit, versions, resume flag and trained env steps (not its start time, wall time or the raw env's
steps/s measured beside training); the tables.
"""

from __future__ import annotations

import gzip
import io
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ray = pytest.importorskip("ray")

from precondrl.experiments import reproduce as rp  # noqa: E402

TIMING = {"time/sps", "time/rollout_s", "time/update_s", "time/wall_s", "time/eval_s"}
SESSION_TIMING = {"started", "wall_s", "train_steps_per_s", "raw_env_steps_per_s_before", "raw_env_steps_per_s_after",
                  "train_to_raw_ratio"}
SUITE = {
    "name": "tiny",
    "banner": "tiny suite: a test",
    "cells": [
        {"env": "minigrid-om-1dlh", "method": "baseline", "seed": 0, "steps": 512, "verifiers": ["sv"], "episodes": 4,
         "set": {"n_envs": 4, "n_steps": 64, "epochs": 1, "minibatches": 2, "hidden": 16, "rnd_hidden": 16,
                 "rnd_out": 16, "checkpoint_every": 1}},
        {"env": "astoria-taxi", "method": "se", "seed": 0, "steps": 600, "episodes": 20,
         "set": {"graph": "astoria-zone7", "hidden": 16, "iterations": 6, "n_envs": 4, "learning_starts": 200,
                 "train_every": 64, "goals_per_batch": 4, "uniform_per_goal": 64, "buffer_size": 20000,
                 "checkpoint_every": 300, "log_every": 200, "table_refresh": 700}},
    ],
}


@pytest.fixture
def local_ray() -> Iterator[Any]:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        ray.shutdown()


def _run(tmp_path: Path, backend: str) -> Path:
    suite = rp.parse_suite({**SUITE, "runs": str(tmp_path / backend / "runs"),
                            "results": str(tmp_path / backend / "results")})
    out = io.StringIO()
    summary = rp.reproduce(suite, backend=backend, jobs=2, report=False, stream=out, poll_s=0.5)
    assert summary.exit_code == 0, out.getvalue() + "\n".join(o.error or "" for o in summary.outcomes)
    assert sorted(o.status for o in summary.outcomes) == ["done", "done"]
    return tmp_path / backend / "results"


def _rows(path: Path) -> list[dict[str, Any]]:
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING} for line in path.read_text().splitlines()]


def _meta(path: Path) -> dict[str, Any]:
    meta = json.loads(path.read_text())
    return {"finished": meta["finished"],
            "sessions": [{k: v for k, v in s.items() if k not in SESSION_TIMING} for s in meta["sessions"]]}


def _deterministic(path: Path) -> Any:
    if path.name == "meta.json":
        return _meta(path)
    if path.name.startswith("eval_"):
        return {k: v for k, v in json.loads(path.read_text()).items() if k not in ("wall_s", "eval_wall_s")}
    if path.name == "metrics.jsonl":
        return _rows(path)
    if path.suffix == ".gz":
        return path.read_bytes(), gzip.decompress(path.read_bytes())
    return path.read_text()


@pytest.mark.serial  # a local Ray instance inside a pytest-xdist worker hangs
@pytest.mark.expensive  # about 65 s on 2 cores (4-5 min when they are shared): ten `precondrl` subprocesses, a Ray instance
def test_ray_backend_writes_the_local_backends_result_files(tmp_path: Path, local_ray: Any) -> None:
    local = _run(tmp_path, "local")
    on_ray = _run(tmp_path, "ray")
    files = sorted(p.relative_to(local) for p in local.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(on_ray) for p in on_ray.rglob("*") if p.is_file())
    names = {p.name for p in files}
    assert {"eval_baseline.json", "eval_sv.json", "eval_se.json", "eval_greedy.json", "eval_dijkstra.json",
            "trace_baseline.jsonl.gz", "trace_sv.jsonl.gz", "metrics.jsonl", "table.txt", "table.json"} <= names
    for rel in files:
        assert _deterministic(local / rel) == _deterministic(on_ray / rel), rel
    assert (local / "astoria-taxi" / "table.txt").read_text().startswith("tiny suite: a test\n")
    evals = json.loads((on_ray / "minigrid-om-1dlh" / "baseline-s0" / "eval_sv.json").read_text())
    assert evals["episodes"] == 4 and evals["env_steps"] == 512
