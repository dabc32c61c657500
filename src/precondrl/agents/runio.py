"""Run-directory file helpers shared by the agents: atomic checkpoint writes, metric rows on resume."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)`` to a sibling temporary file, then move it over ``path``: an interruption never
    leaves half a file (the suffix is kept, so writers that add or expect one still do)."""
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")
    write(tmp)
    os.replace(tmp, path)


def truncate_metrics(path: Path, global_step: int) -> None:
    """Drop metric rows logged after the checkpoint a run resumes from (they will be trained again)."""
    if not path.exists():
        return
    keep = [line for line in path.read_text().splitlines()
            if line.strip() and json.loads(line).get("global_step", 0) <= global_step]
    path.write_text("".join(line + "\n" for line in keep))
