"""Commit a finished capture-w15 Fetch cell into the tables: files, suite, tables, curves, audit.

Usage: python benchmarks/fetch/finish_cell.py METHOD SEED [FROM]   (run from the repo root)

METHOD is ``se`` or ``sl`` (trained under the zone) or ``baseline`` (trained under the defaults, evaluated as
itself and as SV under the zone: ``fetch_capture.sh baseline:SEED:300000``). FROM (default
``runs/capture/results/fetch-pick-place/METHOD-sSEED``, where ``fetch_capture.sh`` copies a finished cell) is
copied to ``benchmarks/results/fetch-pick-place/METHOD-sSEED`` (a baseline's folder is replaced: its earlier
files belong to another evaluation); SEED joins the METHOD cell of ``benchmarks/suites/paper.toml`` (a cell is
added under the zone if the suite has none). The baseline cell gets the zone as its ``eval_env_set`` once all
its seeds are evaluated under it; until then the script says which are not. For a baseline it prints SV's
paired episodes (the same seeds, a deterministic policy: lost = solved by the baseline, not under SV). Then
the tables (``table.txt`` / ``table.json``), ``curves.png`` and ``benchmarks/audit/results.{json,txt}`` are
rebuilt, and the lines a person still edits are printed (the suite's pinned rows in
``tests/experiments/test_reproduce.py``, the READMEs' numbers). Refuses a cell whose run did not finish or
whose zone is not capture-w15.
"""
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from sv_paired import ZONES  # this folder is on sys.path when the script runs

from precondrl.experiments.suites import load_suite

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from finish import RESULTS, SUITE, rebuild, seeds_by_method  # noqa: E402 (benchmarks/finish.py)

# the zone's fields that differ from the defaults, as the runs' env_config records them
CAPTURE = {k: getattr(ZONES["capture-w15"], k) for k in ("tau_reach", "tau_below", "tau_above", "window")}


def add_seed(text: str, method: str, seed: int) -> str:
    """``text`` (the suite) with ``seed`` in the fetch-pick-place ``method`` cell's seeds (the cell added if absent)."""
    cell = re.compile(r'(\[\[cells\]\]\nenv = "fetch-pick-place"\nmethod = "' + method + r'"\nseeds = \[)([0-9, ]*)(\])')
    m = cell.search(text)
    if m is None:
        zone = ", ".join(f"{k} = {v}" for k, v in CAPTURE.items())
        block = (f'\n[[cells]]\nenv = "fetch-pick-place"\nmethod = "{method}"\nseeds = [{seed}]\nsteps = 150_000\n'
                 f"env_set = {{ {zone} }}\n")
        at = text.index("\n# Astoria taxi")  # the Fetch cells end where the taxi's comment starts
        return text[:at] + block + text[at:]
    seeds = sorted({int(s) for s in m.group(2).split(",") if s.strip()} | {seed})
    return text[:m.start()] + m.group(1) + ", ".join(map(str, seeds)) + m.group(3) + text[m.end():]


def _zone(env_config: dict[str, Any] | None) -> dict[str, Any]:
    return {k: (env_config or {}).get(k) for k in CAPTURE}


def baseline_zone(text: str) -> str:
    """``text`` (the suite) with capture-w15 as the fetch-pick-place baseline cell's ``eval_env_set``."""
    cell = re.compile(r'(\[\[cells\]\]\nenv = "fetch-pick-place"\nmethod = "baseline"\nseeds = \[[0-9, ]*\]\n'
                      r'steps = [0-9_]+\n)((?:eval_env_set = .*\n)?)')
    m = cell.search(text)
    if m is None:
        raise SystemExit(f"{SUITE}: no fetch-pick-place baseline cell (seeds, then steps) to add the zone to")
    zone = ", ".join(f"{k} = {v}" for k, v in CAPTURE.items())
    return text[:m.start()] + m.group(1) + f"eval_env_set = {{ {zone} }}\n" + text[m.end():]


def paired(run: Path) -> tuple[int, int]:
    """SV's episodes lost and gained against the baseline's, from the run's two eval files (same seeds)."""
    evals = [json.loads((run / f"eval_{p}.json").read_text()) for p in ("baseline", "sv")]
    if evals[0]["eval_seed"] != evals[1]["eval_seed"]:
        raise SystemExit(f"{run}: eval_baseline.json and eval_sv.json ran on different seeds; evaluate both again")
    pairs = list(zip(evals[0]["success"], evals[1]["success"], strict=True))
    return sum(b and not v for b, v in pairs), sum(v and not b for b, v in pairs)


def copy_baseline(src: Path, dest: Path, seed: int) -> None:
    """Replace ``dest`` with the baseline run ``src`` evaluated under the zone, and say where the row stands."""
    for p in ("baseline", "sv"):
        got = _zone(json.loads((src / f"eval_{p}.json").read_text()).get("env_config"))
        if got != CAPTURE:
            raise SystemExit(f"{src}/eval_{p}.json: evaluated under {got}, not capture-w15 {CAPTURE}; "
                             f"evaluate with `fetch_capture.sh baseline:{seed}:300000`")
    if src.resolve() != dest.resolve():
        shutil.rmtree(dest, ignore_errors=True)
        shutil.copytree(src, dest)
    lost, gained = paired(dest)
    print(f"SV against baseline seed {seed}, paired episodes: {lost} lost, {gained} gained, net {gained - lost:+d}")
    seeds = sorted(c.seed for c in load_suite("paper").cells if c.row == ("", "fetch-pick-place", "baseline"))
    missing = [s for s in seeds if _zone(json.loads((dest.parent / f"baseline-s{s}" / "eval_sv.json").read_text())
                                          .get("env_config")) != CAPTURE]
    if missing:
        print(f"the baseline cell keeps the default evaluation until seeds {missing} are evaluated under the zone too: "
              "do not commit a row that mixes them")
    else:
        SUITE.write_text(baseline_zone(SUITE.read_text()))


def main() -> None:
    method, seed = sys.argv[1], int(sys.argv[2])
    if method not in ("se", "sl", "baseline"):
        raise SystemExit(f"finish_cell.py commits se, sl or baseline cells, not {method!r}")
    src = Path(sys.argv[3]) if len(sys.argv) > 3 else Path(f"runs/capture/results/fetch-pick-place/{method}-s{seed}")
    meta, config = (json.loads((src / f).read_text()) for f in ("meta.json", "config.json"))
    if not meta.get("finished"):
        raise SystemExit(f"{src}: the run did not finish (meta.json has no finished: true)")
    dest = RESULTS / "fetch-pick-place" / f"{method}-s{seed}"
    if method == "baseline":
        copy_baseline(src, dest, seed)
    else:
        if _zone(config.get("env_config")) != CAPTURE:
            raise SystemExit(f"{src}: env_config {config.get('env_config')} is not capture-w15 {CAPTURE}")
        if src.resolve() != dest.resolve():
            shutil.copytree(src, dest, dirs_exist_ok=True)
        SUITE.write_text(add_seed(SUITE.read_text(), method, seed))
    suite = rebuild()
    subprocess.run([sys.executable, "-m", "precondrl.cli", "plot", "fetch-pick-place"], check=True)
    print("now edit: tests/experiments/test_reproduce.py's pinned Fetch rows ->", seeds_by_method(suite, "fetch-pick-place"))
    print("and the numbers in README.md, benchmarks/README.md (table block, SE/SL bullets, audit) and docs/experiments.md")


if __name__ == "__main__":
    main()
