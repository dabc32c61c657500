"""``precondrl report`` and its statistics: built from a tiny results folder, rendered in headless Chromium."""

from __future__ import annotations

import base64
import gzip
import json
import os
import re
import select
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rliable")
pytest.importorskip("matplotlib")

from precondrl.cli import main
from precondrl.core.errors import PrecondError
from precondrl.experiments import stats
from precondrl.experiments.report import ReportError, build_report, resolve_results
from precondrl.experiments.tables import collect_rows

MG = "minigrid-om-1dlh"
TAXI = "astoria-taxi"
COMMIT = "0123456789abcdef0123456789abcdef01234567"
CPU = "Test CPU (family 1, model 2)"
REPO = Path(__file__).resolve().parents[2]
KINDS = ("fired", "autofired", "blocked", "ambiguous", "illegal")

BOX = "front_is_box & ~box_opened"


def _event(placement: str, kind: str, legal: bool | None, front_is_box: bool, blocked: bool = False) -> dict[str, Any]:
    return {"step": 1, "episode": 0, "placement": placement, "kind": kind, "policy_action": 5, "executed_action": 5,
            "structural": ["toggle_box"], "legal": legal, "rules": {"toggle_box": BOX},
            "values": {"front_is_box": front_is_box, "box_opened": False}, "active_subgoal": "box_opened",
            "blocked": ["toggle_box"] if blocked else [], "reset_seed": 1_000_000}


def _cell(root: Path, env: str, run: str, placement: str, seed: int, success: list[int], *, method: str | None = None,
          events: list[dict[str, Any]] | None = None, curve: dict[str, Any] | None = None) -> None:
    """A run folder as `precondrl train` + `eval` leave it (config, meta, metrics, eval, gzipped trace)."""
    d = root / env / run
    d.mkdir(parents=True, exist_ok=True)
    method = method or placement
    (d / "config.json").write_text(json.dumps({"env_id": env, "placement": placement, "seed": seed}))
    meta = {"sessions": [{"git_commit": COMMIT, "started": "2026-12-01T00:00:00",
                          "versions": {"python": "3.11.7", "cpu": CPU, "numpy": "2.4.6", "torch": "2.13.0+cpu"}}],
            "finished": True}
    (d / "meta.json").write_text(json.dumps(meta))
    if curve is not None:
        (d / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in curve["rows"]) + "\n")
    counts = dict.fromkeys(KINDS, 0)
    if events is not None:
        for e in events:
            counts[e["kind"]] += 1
        with gzip.open(d / f"trace_{method}.jsonl.gz", "wt") as fh:
            fh.write("".join(json.dumps(e) + "\n" for e in events))
    res = {"env_id": env, "placement": method, "run_placement": placement, "seed": seed,
           "success_rate": float(np.mean(success)), "success": success, "episodes": len(success),
           "env_steps": 20_000, "norm_return": None, "trace_counts": counts if events is not None else {"illegal": 0},
           "trace": f"trace_{method}.jsonl"}
    (d / f"eval_{method}.json").write_text(json.dumps(res))


def _curve(env: str, values: list[float], key: str = "success_recent", step: str = "global_step") -> dict[str, Any]:
    return {"rows": [{step: 2048 * (i + 1), key: v} for i, v in enumerate(values)]}


def make_results(root: Path) -> Path:
    """MiniGrid: 2 baseline seeds (also evaluated under SV), 3 SE, 1 SL; the taxi: eval files only, no trace."""
    for s, succ in ((0, [1, 1, 0, 1]), (1, [1, 0, 0, 1])):
        base_events = [_event("observe", "fired", True, True), _event("observe", "illegal", False, False)]
        _cell(root, MG, f"baseline-s{s}", "baseline", s, succ, events=base_events,
              curve=_curve(MG, [float("nan"), 0.0, 0.2, 0.5, 0.75]))
        sv_events = [_event("sv", "blocked", None, False, blocked=True), _event("sv", "fired", True, True)]
        _cell(root, MG, f"baseline-s{s}", "baseline", s, [1, 1, 1, 0], method="sv", events=sv_events)
    for s in range(3):
        _cell(root, MG, f"se-s{s}", "se", s, [1, 1, 1, 1], events=[_event("se", "autofired", True, True)] * 2,
              curve=_curve(MG, [0.5, 1.0, 1.0]))
    _cell(root, MG, "sl-s0", "sl", 0, [1, 1, 1, 0], events=[_event("sl", "fired", True, True)],
          curve=_curve(MG, [0.1, 0.6, 0.9]))
    for s in range(2):
        for p in ("se", "sv"):
            _cell(root, TAXI, f"{p}-s{s}", p, s, [1] * 5,
                  curve=_curve(TAXI, [0.5, 1.0], key="train_success", step="env_steps"))
    return root


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = make_results(tmp_path_factory.mktemp("results"))
    out = tmp_path_factory.mktemp("report")
    page, md = build_report(resolve_results([str(root)]), out, reps=200, seed=0)  # no Fetch results in it
    return root, page, md


# --------------------------------------------------------------------------- statistics


def test_iqm_is_rliables_and_trims_a_quarter_from_each_end():
    from rliable import metrics

    x = [0.1, 0.9, 0.5, 0.4, 0.7, 0.3, 1.0, 0.0]
    assert stats.iqm(x) == pytest.approx(np.mean(sorted(x)[2:6])) == pytest.approx(metrics.aggregate_iqm(np.c_[x]))
    assert stats.iqm([0.2, 0.5, 0.9]) == pytest.approx(np.mean([0.2, 0.5, 0.9]))  # n = 3 trims nothing
    assert stats._trimmed_mean(np.c_[x]) == pytest.approx(metrics.aggregate_iqm(np.c_[x]))


def test_iqm_interval_is_seeded_contains_the_point_and_leaves_numpys_rng_alone():
    x = np.random.default_rng(3).uniform(size=10)
    np.random.seed(123)
    before = np.random.get_state()
    a = stats.iqm_interval(x, reps=300, seed=7)
    after = np.random.get_state()
    assert all(np.array_equal(u, v) if isinstance(u, np.ndarray) else u == v for u, v in zip(before, after, strict=True))
    assert a == stats.iqm_interval(x, reps=300, seed=7)  # same inputs, same interval
    assert a.low <= a.point <= a.high and a.n == 10 and a.reps == 300 and a.confidence == 0.95
    assert stats.iqm_interval(x, reps=300, seed=8) != a  # another seed, another resampling
    one = stats.iqm_interval([0.4], reps=50)
    assert (one.point, one.low, one.high, one.n) == (0.4, 0.4, 0.4, 1)


def test_probability_of_improvement_matches_rliable_and_counts_ties_as_half():
    from rliable import metrics

    rng = np.random.default_rng(0)
    for _ in range(20):
        x, y = rng.integers(0, 4, size=(2, 5)) / 4
        assert stats._poi(np.c_[x], np.c_[y]) == pytest.approx(metrics.probability_of_improvement(np.c_[x], np.c_[y]))
    assert stats.probability_of_improvement([1.0, 1.0], [1.0, 1.0], reps=50).point == 0.5
    iv = stats.probability_of_improvement([0.9, 1.0, 0.95], [0.5, 0.6, 0.55], reps=200)
    assert (iv.point, iv.low, iv.high) == (1.0, 1.0, 1.0)
    iv = stats.probability_of_improvement([0.9, 0.5, 0.95], [0.6, 0.6, 0.55], reps=200)
    assert iv.point == pytest.approx(6 / 9) and 0.0 <= iv.low <= iv.point <= iv.high <= 1.0


def test_performance_profile_is_the_fraction_of_runs_above_each_threshold():
    p = stats.performance_profiles({"a": [0.2, 0.6, 1.0], "b": [0.5]}, [0.0, 0.5, 0.9, 1.0], reps=100)
    assert p["a"].fraction == pytest.approx([1.0, 2 / 3, 1 / 3, 0.0]) and p["a"].n == 3
    assert p["b"].fraction == [1.0, 0.0, 0.0, 0.0] and p["b"].low == p["b"].high == p["b"].fraction
    assert all(lo <= f <= hi for lo, f, hi in zip(p["a"].low, p["a"].fraction, p["a"].high, strict=True))


def test_bad_scores_are_typed_errors_that_name_them():
    for bad, words in (([], "no runs"), ([0.5, float("nan")], "finite"), ([[0.1, 0.2]], "shape"),
                       (["x"], "numbers")):
        with pytest.raises(stats.StatsInputError, match=words) as err:
            stats.iqm_interval(bad)
        assert isinstance(err.value, PrecondError)
    with pytest.raises(stats.StatsInputError, match="reps must be a positive integer.*0"):
        stats.iqm_interval([0.5], reps=0)
    with pytest.raises(stats.StatsInputError, match="no methods"):
        stats.performance_profiles({}, [0.5])


# --------------------------------------------------------------------------- the report


def test_rows_carry_iqm_and_ci_over_their_seeds(report):
    root, _, _ = report
    rows = {r["method"]: r for r in collect_rows(MG, root, reps=200)}
    assert set(rows) == {"baseline", "sv", "se", "sl"}
    b = rows["baseline"]
    assert b["seeds"] == [0, 1] and b["success_runs"] == [0.75, 0.5] and b["n_seeds"] == 2
    assert b["iqm"] == pytest.approx(0.625) and b["ci_low"] == 0.5 and b["ci_high"] == 0.75
    assert rows["se"]["iqm"] == rows["se"]["ci_low"] == rows["se"]["ci_high"] == 1.0
    assert rows["sl"]["n_seeds"] == 1 and rows["sl"]["ci_low"] == rows["sl"]["ci_high"] == 0.75
    assert collect_rows(MG, root, reps=200) == collect_rows(MG, root, reps=200)


def test_report_is_one_self_contained_page_with_every_section(report):
    root, page, md = report
    text = page.read_text()
    srcs = re.findall(r'<img src="([^"]*)"', text)
    assert len(srcs) == 6  # MiniGrid and the taxi: profiles, curves, BN
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    assert all(base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n" for s in srcs)
    assert not re.search(r'(src|href)="(?!data:|#)', text)  # no external resource, only in-page links
    for heading in ("Tables beside the paper", "Statistics against the baseline", "Learning curves",
                    "Precondition BNs", "Traceability", "Provenance"):
        assert f">{heading}</h2>" in text and f"## {heading}" in md.read_text()
    assert str(root.resolve() / MG) in text  # the folders it read are named
    assert "fetch-pick-place: no results" in text
    # the paper's numbers beside ours, every row with IQM [CI]
    assert "88.8 +- 6.1" in text and "98.2 +- 0.3" in text
    assert "62.5 [50.0, 75.0]" in text and "100.0 [100.0, 100.0]" in text
    # provenance of every cell: commit, CPU, package versions
    assert text.count(COMMIT[:10]) == 2 * 2 + 3 + 1 + 4 and CPU in text and "torch 2.13.0+cpu" in text
    # images for the Markdown lie beside it
    links = re.findall(r"!\[[^]]*\]\((img/[^)]+)\)", md.read_text())
    assert len(links) == 6 and all((md.parent / link).stat().st_size > 1000 for link in links)


def _md_rows(md: Path, first_cell: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split("|")] for line in md.read_text().splitlines()
            if line.startswith(f"| {first_cell}")]


def test_traceability_counts_per_placement_and_rule(report):
    _, _, md = report
    rows = {(r[0], r[1].split(":")[0]): r for r in _md_rows(md, "") if len(r) == 8 and r[2].isdigit()}
    # columns: method, rule, traces, fired, auto-fired, blocked, illegal, ambiguous
    assert rows[("PPO + RND (baseline)", "toggle_box")][2:] == ["2", "2", "0", "0", "2", "0"]
    assert rows[("SV: PPO + RND", "toggle_box")][2:] == ["2", "2", "0", "2", "0", "0"]
    assert rows[("SE: PPO + RND", "toggle_box")][2:] == ["3", "0", "6", "0", "0", "0"]
    assert rows[("SL: PPO + RND", "toggle_box")][2:] == ["1", "1", "0", "0", "0", "0"]
    assert rows[("SE: GNN + HER", "(all rules")][2:] == ["0", "-", "-", "-", "0", "-"]
    audit = {r[0]: r for r in _md_rows(md, "") if len(r) == 7 and "/" in r[1]}
    # method, traces / cells, episodes, events, illegal firings (recomputed), violations, counts match eval
    assert audit["PPO + RND (baseline)"][1:] == ["2 / 2", "8", "4", "2", "0", "yes"]
    assert audit["SE: PPO + RND"][1:] == ["3 / 3", "12", "6", "0", "0", "yes"]
    assert audit["SE: GNN + HER"][1:] == ["0 / 2", "10", "0", "0", "0", "-"]


def test_statistics_compare_with_the_baseline(report):
    _, _, md = report
    rows = {r[0]: r for r in _md_rows(md, "S") if len(r) == 5}
    # method, n, IQM [CI], P(method > baseline) [CI], n baseline
    assert rows["SE: PPO + RND"][1:] == ["3", "100.0 [100.0, 100.0]", "1.00 [1.00, 1.00]", "2"]
    assert rows["SV: PPO + RND"][3].startswith("0.75 [")  # 0.75 ties 0.75, beats 0.5: (1 + 0.5 + 1 + 0.5) / 4
    assert rows["SE: GNN + HER"][3] == "- (no baseline row)"


@pytest.mark.expensive
def test_report_is_deterministic_and_its_cli(report, tmp_path, capsys):
    root, page, _ = report
    again, _ = build_report(resolve_results([str(root)]), tmp_path / "again", reps=200, seed=0)
    assert again.read_bytes() == page.read_bytes()
    out = tmp_path / "cli"
    assert main(["report", "--results", str(root), "--out", str(out), "--reps", "100"]) == 0
    assert "report written to" in capsys.readouterr().out and (out / "index.html").exists()
    assert (out / "report.md").exists() and len(list((out / "img").glob("*.png"))) == 6
    assert main(["report", "--results", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "nowhere" in err and "does not exist" in err
    assert main(["report", "--results", f"atari={root}", "--out", str(out)]) == 2
    assert "unknown ENV 'atari'" in capsys.readouterr().err


def test_results_specs_and_an_empty_folder(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    got = resolve_results([str(a), f"{TAXI}={b}"])
    assert got[MG] == a and got[TAXI] == b and set(got) == {MG, "fetch-pick-place", TAXI}
    with pytest.raises(ReportError, match="no eval_<placement>.json for any domain"):
        build_report({MG: a}, tmp_path / "out", reps=10)


# --------------------------------------------------------------------------- headless Chromium


def _chromium() -> str | None:
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)


class _Chromium:
    """Headless Chromium driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``).

    Chromium reads NUL-terminated JSON messages on fd 3 and writes its answers on fd 4.
    """

    def __init__(self, exe: str, timeout: float = 90.0) -> None:
        self.timeout = timeout
        self.profile = tempfile.mkdtemp(prefix="chromium-profile-")
        to_r, self._w = os.pipe()
        self._r, from_w = os.pipe()

        def child() -> None:
            r, w = os.dup(to_r), os.dup(from_w)  # dup first: dup2 onto the fd's own number keeps close-on-exec
            os.dup2(r, 3)
            os.dup2(w, 4)
            os.set_inheritable(3, True)
            os.set_inheritable(4, True)

        args = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-extensions", "--window-size=1400,3000", f"--user-data-dir={self.profile}",
                "--remote-debugging-pipe", "about:blank"]
        self.proc = subprocess.Popen(args, preexec_fn=child, close_fds=False, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        os.close(to_r)
        os.close(from_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict[str, Any]] = []

    def send(self, method: str, params: dict[str, Any] | None = None, session: str | None = None) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + self.timeout
        while True:
            m = self._read(deadline)
            if m.get("id") == self._id:
                assert "error" not in m, f"{method}: {m['error']}"
                return dict(m["result"])
            self.events.append(m)

    def wait_for(self, event: str) -> dict[str, Any]:
        seen = next((e for e in self.events if e.get("method") == event), None)
        deadline = time.monotonic() + self.timeout
        while seen is None:
            m = self._read(deadline)
            self.events.append(m)
            seen = m if m.get("method") == event else None
        return seen

    def _read(self, deadline: float) -> dict[str, Any]:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no answer from chromium in {self.timeout} s")
            ready, _, _ = select.select([self._r], [], [], left)
            if ready:
                chunk = os.read(self._r, 1 << 20)
                if not chunk:
                    err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
                    raise RuntimeError(f"chromium closed its DevTools pipe: {err[-2000:]}")
                self._buf += chunk
        raw, self._buf = self._buf.split(b"\0", 1)
        return dict(json.loads(raw))

    def close(self) -> None:
        try:
            os.write(self._w, json.dumps({"id": self._id + 1, "method": "Browser.close"}).encode() + b"\0")
            self.proc.wait(15)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()
        finally:
            os.close(self._w)
            os.close(self._r)
            if self.proc.stderr:
                self.proc.stderr.close()
            shutil.rmtree(self.profile, ignore_errors=True)


def render_in_chromium(page: Path, screenshot: Path) -> dict[str, Any]:
    """Load ``page`` in headless Chromium; return its image states and console errors; write a screenshot."""
    exe = _chromium()
    if exe is None:
        pytest.skip("Debian's chromium is not installed (apt-get install chromium); .ci/run installs it")
    browser = _Chromium(exe)
    try:
        target = browser.send("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = browser.send("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Page.enable", "Runtime.enable", "Log.enable"):
            browser.send(domain, session=session)
        browser.send("Emulation.setDeviceMetricsOverride",
                     {"width": 1400, "height": 3000, "deviceScaleFactor": 1, "mobile": False}, session=session)
        browser.send("Page.navigate", {"url": page.resolve().as_uri()}, session=session)
        browser.wait_for("Page.loadEventFired")
        probe = ("JSON.stringify({ready: document.body.getAttribute('data-report-ready'), "
                 "counted: document.body.getAttribute('data-images'), title: document.title, "
                 "images: Array.from(document.images).map(i => ({data: i.src.startsWith('data:image/png;base64,'), "
                 "complete: i.complete, width: i.naturalWidth}))})")
        value = browser.send("Runtime.evaluate", {"expression": probe, "returnByValue": True}, session=session)
        state = dict(json.loads(value["result"]["value"]))
        shot = browser.send("Page.captureScreenshot", {"format": "png"}, session=session)
        screenshot.write_bytes(base64.b64decode(shot["data"]))
        state["errors"] = [e for e in browser.events if e.get("method") == "Runtime.exceptionThrown"
                           or (e.get("method") == "Runtime.consoleAPICalled" and e["params"]["type"] in ("error", "assert"))
                           or (e.get("method") == "Log.entryAdded" and e["params"]["entry"]["level"] == "error")]
        return state
    finally:
        browser.close()


def _assert_renders(page: Path, screenshot: Path, n_images: int | None = None) -> None:
    state = render_in_chromium(page, screenshot)
    assert state["errors"] == [], state["errors"]
    assert state["title"].startswith("precondrl: results report")
    assert state["images"] and all(i["data"] and i["complete"] and i["width"] > 0 for i in state["images"]), state
    assert state["ready"] == "ok" and state["counted"] == f"{len(state['images'])}/{len(state['images'])}"
    if n_images is not None:
        assert len(state["images"]) == n_images
    png = screenshot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


@pytest.mark.expensive
def test_report_renders_in_headless_chromium(report, tmp_path):
    _, page, _ = report
    _assert_renders(page, tmp_path / "report.png", n_images=6)


@pytest.mark.expensive
def test_committed_canonical_report_renders_in_headless_chromium(tmp_path):
    page = REPO / "benchmarks" / "report" / "index.html"
    if not page.exists():
        pytest.skip(f"no committed report at {page}; build it with `precondrl report`")
    shot = Path(os.environ.get("PRECONDRL_REPORT_SCREENSHOT", tmp_path / "canonical.png"))
    _assert_renders(page, shot)
    text = page.read_text()
    for env in (MG, "fetch-pick-place", TAXI):
        assert f"Tables beside the paper: {env}" in text
