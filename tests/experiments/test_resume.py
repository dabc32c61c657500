"""Kill and resume: ``precondrl train`` killed with a real SIGKILL mid-run, then ``--resume``.

PPO+RND (sync and async rollouts) and the taxi's GNN end with the uninterrupted run's exact
weights and metrics (timing columns aside); SAC+HER, whose resume cuts the episode in flight,
ends as a complete, consistent run. A truncated or garbage checkpoint raises
:class:`~precondrl.core.errors.CheckpointError` naming the file and what to do.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from precondrl.agents.runio import (
    JOURNAL,
    CheckpointFiles,
    MetricKeyError,
    atomic_write,
    metric_key,
    metric_rows,
    read_metrics,
    recover_checkpoint,
    truncate_metrics,
    write_metrics_row,
)
from precondrl.core.errors import CheckpointError

PPO_ENV = "minigrid-om-1dlh"
PPO_SET = ["n_envs=4", "n_steps=64", "epochs=2", "minibatches=2", "hidden=32", "rnd_hidden=32", "rnd_out=16",
           "checkpoint_every=3"]
PPO_STEPS = 16 * 256  # 16 updates, a checkpoint after every third
TAXI_SET = ["graph=astoria-zone7", "hidden=16", "iterations=6", "n_envs=4", "learning_starts=300", "train_every=64",
            "goals_per_batch=4", "uniform_per_goal=64", "buffer_size=20000", "checkpoint_every=1000", "log_every=500",
            "table_refresh=700"]
TAXI_STEPS = 8000
FETCH_SET = ["learning_starts=100", "batch_size=32", "net_arch=[32, 32]", "buffer_size=2000", "eval_every=100",
             "eval_episodes=1", "checkpoint_every=100"]
FETCH_STEPS = 600
# wall-clock columns, namespaced and (files written before the namespaces) flat: never equal across two runs
TIMING = {"time/sps", "time/rollout_s", "time/update_s", "time/wall_s", "time/eval_s",
          "sps", "rollout_s", "update_s", "wall_s", "eval_s"}


# ---------------------------------------------------------------------------------------------- helpers
def _cli(env: str, placement: str, steps: int, out: Path, sets: list[str]) -> list[str]:
    return [sys.executable, "-m", "precondrl.cli", "train", env, "--placement", placement, "--steps", str(steps),
            "--seed", "0", "--out", str(out), "--no-progress", "--set", *sets]


def _run(args: list[str], cwd: Path) -> None:
    res = subprocess.run(args, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]


class _Background:
    """The uninterrupted run, beside the killed one (two cores: the test takes about half as long)."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        self.log = cwd / "uninterrupted.log"
        with self.log.open("w") as fh:
            self.proc = subprocess.Popen(args, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT)

    def wait(self) -> None:
        try:
            rc = self.proc.wait(timeout=300)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
        assert rc == 0, self.log.read_text()[-3000:]


def _kill_when(args: list[str], cwd: Path, ready: Callable[[], bool], what: str) -> None:
    """Start ``args``, SIGKILL it as soon as ``ready()`` holds, and check it really died mid-run."""
    with (cwd / "killed.log").open("w") as log:
        proc = subprocess.Popen(args, cwd=cwd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            deadline = time.monotonic() + 240
            while not ready():
                assert proc.poll() is None, f"the run ended before {what}:\n{(cwd / 'killed.log').read_text()[-3000:]}"
                assert time.monotonic() < deadline, f"no {what} within 240 s"
                time.sleep(0.01)
            os.kill(proc.pid, signal.SIGKILL)
            assert proc.wait(timeout=30) == -signal.SIGKILL
        finally:
            try:  # what it started (PPO's rollout worker) goes too: it is our own process group
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def _rows(path: Path) -> list[dict[str, Any]]:
    lines = path.read_text().splitlines()
    return [{k: v for k, v in json.loads(line).items() if k not in TIMING} for line in lines if line.strip()]


def _same_rows(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    return json.dumps(a) == json.dumps(b)  # NaN-aware (NaN != NaN, but its JSON text is equal)


def _assert_tensors_equal(a: Any, b: Any, where: str = "") -> None:
    """Exact equality of two nested checkpoint structures (tensors, arrays, numbers, dicts, lists)."""
    if isinstance(a, torch.Tensor):
        same = isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
        assert same, f"{where} differs"
    elif isinstance(a, np.ndarray):
        same = isinstance(b, np.ndarray) and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        assert same, f"{where} differs"
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_tensors_equal(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_tensors_equal(x, y, f"{where}[{i}]")
    else:
        assert a == b or (a != a and b != b), where


def _n_rows(path: Path) -> int:
    return len(read_metrics(path)) if path.exists() else 0


def _tb_steps(tb: Path, tag: str) -> list[int]:
    """The steps TensorBoard shows for ``tag`` (after it purges what a killed session logged twice)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    steps: list[int] = []
    for run in sorted({p.parent for p in tb.rglob("events.out.tfevents.*")}):
        acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
        acc.Reload()
        if tag in acc.Tags()["scalars"]:
            steps += [e.step for e in acc.Scalars(tag)]
    return steps


# ---------------------------------------------------------------------------------------------- PPO + RND
@pytest.mark.expensive
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_ppo_rnd_killed_and_resumed_equals_the_uninterrupted_run(tmp_path, mode):
    pytest.importorskip("minigrid")
    sets = [*PPO_SET, f"async_rollout={'true' if mode == 'async' else 'false'}"]
    full, cut = tmp_path / "full", tmp_path / "cut"
    uninterrupted = _Background(_cli(PPO_ENV, "se", PPO_STEPS, full, sets), tmp_path)
    # killed between two checkpoints: rows 4.. were logged after the checkpoint at update 3
    _kill_when(_cli(PPO_ENV, "se", PPO_STEPS, cut, sets), tmp_path,
               lambda: (cut / "checkpoint.pt").exists() and _n_rows(cut / "metrics.jsonl") >= 4, "4 updates")
    assert _n_rows(cut / "metrics.jsonl") < 16 and not json.loads((cut / "meta.json").read_text()).get("finished")
    _run([sys.executable, "-m", "precondrl.cli", "train", PPO_ENV, "--out", str(cut), "--resume", "--no-progress"],
         tmp_path)
    uninterrupted.wait()

    a, b = (torch.load(run / "checkpoint.pt", weights_only=False) for run in (full, cut))
    assert a["global_step"] == b["global_step"] == PPO_STEPS and a["update_idx"] == b["update_idx"] == 16
    for key in ("net", "rnd_pred", "rnd_target", "opt", "obs_rms", "ret_rms", "rff", "torch_rng"):
        _assert_tensors_equal(a[key], b[key], key)  # the same final weights, optimiser and RND statistics
    full_rows, cut_rows = _rows(full / "metrics.jsonl"), _rows(cut / "metrics.jsonl")
    assert [r["update"] for r in cut_rows] == list(range(1, 17))  # no row missing, none twice
    assert _same_rows(full_rows, cut_rows)  # every metric of every update, episodes and losses included
    assert _tb_steps(cut / "tb", "losses/pg_loss") == _tb_steps(full / "tb", "losses/pg_loss") == [256 * k for k in range(1, 17)]
    meta = json.loads((cut / "meta.json").read_text())
    assert meta["finished"] and [s["resume"] for s in meta["sessions"]] == [False, True]
    assert "wall_s" not in meta["sessions"][0] and meta["sessions"][1]["env_steps"] < PPO_STEPS


# ---------------------------------------------------------------------------------------------- GNN (taxi)
@pytest.mark.expensive
def test_taxi_gnn_killed_and_resumed_equals_the_uninterrupted_run(tmp_path):
    pytest.importorskip("networkx")
    from precondrl.experiments.runs import evaluate_run

    full, cut = tmp_path / "full", tmp_path / "cut"
    uninterrupted = _Background(_cli("astoria-taxi", "se", TAXI_STEPS, full, TAXI_SET), tmp_path)
    _kill_when(_cli("astoria-taxi", "se", TAXI_STEPS, cut, TAXI_SET), tmp_path,
               lambda: (cut / "agent" / "checkpoint.pt").exists() and _n_rows(cut / "agent" / "metrics.jsonl") >= 5,
               "5 metric rows")
    assert _n_rows(cut / "agent" / "metrics.jsonl") < TAXI_STEPS // 500
    _run([sys.executable, "-m", "precondrl.cli", "train", "astoria-taxi", "--out", str(cut), "--resume", "--no-progress"],
         tmp_path)
    uninterrupted.wait()

    a, b = (torch.load(run / "agent" / "checkpoint.pt", weights_only=False) for run in (full, cut))
    assert a["counters"]["env_steps"] == b["counters"]["env_steps"] >= TAXI_STEPS
    for key in ("model", "target", "optim", "replay", "rng", "torch_rng", "successes"):
        _assert_tensors_equal(a[key], b[key], key)
    assert {k: v for k, v in a["counters"].items() if k != "wall_s"} == \
        {k: v for k, v in b["counters"].items() if k != "wall_s"}
    full_rows, cut_rows = _rows(full / "agent" / "metrics.jsonl"), _rows(cut / "agent" / "metrics.jsonl")
    assert [r["env_steps"] for r in cut_rows] == list(range(500, TAXI_STEPS + 1, 500))  # no gap, no duplicate
    assert _same_rows(full_rows, cut_rows)
    res = evaluate_run(cut, episodes=20)  # the final checkpoint loads and evaluates
    assert res["episodes"] == 20 and res["env_steps"] == b["counters"]["env_steps"]


# ---------------------------------------------------------------------------------------------- SAC + HER
@pytest.mark.expensive
def test_sac_her_killed_and_resumed_is_a_complete_consistent_run(tmp_path):
    pytest.importorskip("gymnasium_robotics")
    from stable_baselines3.common.save_util import load_from_pkl

    from precondrl.experiments.runs import evaluate_run, load_agent

    run = tmp_path / "cut"
    args = _cli("fetch-pick-place", "se", FETCH_STEPS, run, FETCH_SET)
    _kill_when(args, tmp_path, lambda: (run / "checkpoint.zip").exists() and _n_rows(run / "metrics.jsonl") >= 2,
               "2 evaluations")
    assert _n_rows(run / "metrics.jsonl") < FETCH_STEPS // 100
    _run([sys.executable, "-m", "precondrl.cli", "train", "fetch-pick-place", "--out", str(run), "--resume",
          "--no-progress"], tmp_path)

    steps = [r["global_step"] for r in read_metrics(run / "metrics.jsonl")]
    assert steps == list(range(100, FETCH_STEPS + 1, 100))  # every evaluation once: no gap, no duplicate
    assert not (run / JOURNAL).exists()
    agent, _ = load_agent(run)  # the final checkpoint loads ...
    assert agent.model.num_timesteps == FETCH_STEPS
    buf = load_from_pkl(run / "replay_buffer.pkl")  # ... with the buffer of the same step (one commit)
    assert FETCH_STEPS - 2 <= buf.pos <= FETCH_STEPS  # a resume redoes (or drops) the step its checkpoint was taken in
    assert np.isfinite(buf.observations["observation"][: buf.pos]).all()
    with np.load(run / "replay_actions.npz") as log:
        assert len(log["actions"]) == buf.pos and len(log["resets"]) == 1  # the resume's env reset is logged
    res = evaluate_run(run, episodes=2)  # ... and evaluates
    assert res["episodes"] == 2 and 0.0 <= res["success_rate"] <= 1.0
    tb = _tb_steps(run / "tb", "train/actor_loss")  # what the killed session logged after its checkpoint is hidden
    assert tb and tb == sorted(set(tb)) and tb[-1] <= FETCH_STEPS
    meta = json.loads((run / "meta.json").read_text())
    assert meta["finished"] and [s["resume"] for s in meta["sessions"]] == [False, True]


# ---------------------------------------------------------------------------------------------- corrupt files
def _toy_ppo(tmp_path: Path) -> tuple[Path, Callable[[Path], None]]:
    from toys import KeyDoorLine, key_door_bn

    from precondrl import Enforcer
    from precondrl.agents.ppo_rnd import PPORND, PPORNDConfig

    def make() -> PPORND:
        return PPORND(lambda: Enforcer(KeyDoorLine(max_steps=30), key_door_bn()),
                      PPORNDConfig(total_steps=512, seed=0, n_envs=4, n_steps=64, epochs=1, minibatches=2, hidden=16,
                                   rnd_hidden=16, rnd_out=8))

    def resume(run: Path) -> None:
        make().learn(run, resume=True)

    make().learn(tmp_path / "run")
    return tmp_path / "run" / "checkpoint.pt", resume


def _toy_gnn(tmp_path: Path) -> tuple[Path, Callable[[Path], None]]:
    pytest.importorskip("networkx")
    from precondrl.domains.astoria.gnn_config import GNNHERConfig
    from precondrl.domains.astoria.gnn_trainer import GNNHERTrainer

    cfg = dict(graph="astoria-zone7", steps=300, hidden=8, iterations=4, n_envs=2, learning_starts=100, train_every=64,
               goals_per_batch=2, uniform_per_goal=16, buffer_size=2000, checkpoint_every=1000, log_every=1000)
    def resume(run: Path) -> None:
        GNNHERTrainer(GNNHERConfig(**cfg), run_dir=run).train()

    GNNHERTrainer(GNNHERConfig(**cfg), run_dir=tmp_path / "run").train()
    return tmp_path / "run" / "checkpoint.pt", resume


def _toy_sac(tmp_path: Path) -> tuple[Path, Callable[[Path], None]]:
    pytest.importorskip("gymnasium_robotics")
    from precondrl.agents.sac_her import SACHERAgent, SACHERConfig
    from precondrl.domains.fetch import make_env

    cfg = SACHERConfig(total_steps=120, learning_starts=50, batch_size=16, net_arch=(16, 16), buffer_size=500,
                       eval_every=10**9, eval_episodes=1, checkpoint_every=10**9)
    def resume(run: Path) -> None:
        SACHERAgent(lambda: make_env("se"), cfg).learn(run, resume=True)

    SACHERAgent(lambda: make_env("se"), cfg).learn(tmp_path / "run")
    return tmp_path / "run" / "checkpoint.zip", resume


@pytest.mark.expensive
@pytest.mark.parametrize("agent", ["ppo_rnd", "gnn_her", "sac_her"])
def test_a_truncated_or_garbage_checkpoint_is_a_checkpoint_error_naming_the_file_and_the_fix(tmp_path, agent):
    ckpt, resume = {"ppo_rnd": _toy_ppo, "gnn_her": _toy_gnn, "sac_her": _toy_sac}[agent](tmp_path)
    good = ckpt.read_bytes()
    for name, bad in (("truncated", good[: len(good) // 2]), ("garbage", bytes(range(256)) * 40)):
        ckpt.write_bytes(bad)
        with pytest.raises(CheckpointError) as err:
            resume(ckpt.parent)
        msg = str(err.value)
        assert str(ckpt) in msg, (name, msg)
        assert "without --resume" in msg and "snapshot" in msg, (name, msg)  # what to do
    if agent == "sac_her":  # the replay buffer beside the model too
        ckpt.write_bytes(good)
        pkl = ckpt.parent / "replay_buffer.pkl"
        pkl.write_bytes(pkl.read_bytes()[:100])
        with pytest.raises(CheckpointError, match="replay_buffer.pkl.*cannot be read.*without --resume"):
            resume(ckpt.parent)


@pytest.mark.expensive
def test_cli_resume_of_a_garbage_checkpoint_exits_2_and_says_what_to_do(tmp_path, capsys):
    pytest.importorskip("minigrid")
    from precondrl.cli import main

    out = tmp_path / "r"
    assert main(["train", PPO_ENV, "--placement", "se", "--steps", "256", "--out", str(out), "--no-progress",
                 "--set", *PPO_SET]) == 0
    (out / "checkpoint.pt").write_bytes(b"\x00garbage")
    capsys.readouterr()
    assert main(["train", PPO_ENV, "--out", str(out), "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert str(out / "checkpoint.pt") in err and "without --resume" in err


@pytest.mark.expensive
def test_a_run_killed_before_its_first_checkpoint_resumes_by_starting_over(tmp_path):
    pytest.importorskip("minigrid")
    from precondrl.experiments.runs import train

    sets = dict(n_envs=4, n_steps=64, epochs=1, minibatches=2, hidden=16, rnd_hidden=16, rnd_out=8, checkpoint_every=2)
    full = train(PPO_ENV, "se", 1024, 0, tmp_path / "full", progress=False, agent_overrides=sets)
    run = train(PPO_ENV, "se", 1024, 0, tmp_path / "cut", progress=False, agent_overrides=sets)
    (run / "checkpoint.pt").unlink()  # as if killed after logging a row, before the first checkpoint
    rows = (run / "metrics.jsonl").read_text().splitlines()
    (run / "metrics.jsonl").write_text(rows[0] + "\n" + rows[1][:20])  # ... in the middle of the second
    with pytest.warns(UserWarning, match="no checkpoint yet"):
        train(PPO_ENV, "se", 1024, 0, run, resume=True, progress=False)
    assert _same_rows(_rows(full / "metrics.jsonl"), _rows(run / "metrics.jsonl"))
    meta = json.loads((run / "meta.json").read_text())
    assert meta["finished"] and meta["sessions"][1]["restarted"] is True


@pytest.mark.expensive
def test_a_run_whose_metrics_hold_flat_keys_resumes_and_reads_as_the_uninterrupted_run(tmp_path):
    from toys import KeyDoorLine, key_door_bn

    from precondrl import Enforcer
    from precondrl.agents.ppo_rnd import PPORND, PPORNDConfig

    cfg = dict(total_steps=6 * 256, seed=0, checkpoint_every=2, n_envs=4, n_steps=64, epochs=1, minibatches=2,
               hidden=16, rnd_hidden=16, rnd_out=8)

    def make_env() -> Any:
        return Enforcer(KeyDoorLine(max_steps=30), key_door_bn())
    PPORND(make_env, PPORNDConfig(**cfg)).learn(tmp_path / "full")

    class Killed(Exception):
        pass

    def kill_at_update_3(row: dict[str, Any]) -> None:  # one update past the checkpoint at 2
        if row["update"] == 3:
            raise Killed

    cut = tmp_path / "cut"
    with pytest.raises(Killed):
        PPORND(make_env, PPORNDConfig(**cfg)).learn(cut, callback=kill_at_update_3)
    # the file as a run before the namespaced keys wrote it: every key flat
    flat = [{k.split("/", 1)[-1]: v for k, v in row.items()} for row in read_metrics(cut / "metrics.jsonl")]
    (cut / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in flat))
    rows = PPORND(make_env, PPORNDConfig(**cfg)).learn(cut, resume=True)
    assert [r["update"] for r in rows] == [3, 4, 5, 6]  # the row after the checkpoint is redone
    raw = read_metrics(cut / "metrics.jsonl")
    assert "success_recent" in raw[0] and "charts/success_recent" in raw[-1]  # old flat rows, then new ones
    assert [r["global_step"] for r in raw] == [256 * k for k in range(1, 7)]

    def strip(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]

    assert _same_rows(strip(metric_rows(cut / "metrics.jsonl")), strip(metric_rows(tmp_path / "full" / "metrics.jsonl")))


def test_metric_rows_are_written_namespaced_and_read_whichever_form_a_file_holds(tmp_path):
    assert [metric_key(k) for k in ("global_step", "env_steps", "sps", "pg_loss", "success_eval_sv_raw",
                                    "trace_counts_sv", "per_episode_illegal", "train_success", "losses/x")] == [
        "global_step", "env_steps", "time/sps", "losses/pg_loss", "charts/success_eval_sv_raw", "charts/trace_counts_sv",
        "charts/per_episode_illegal", "charts/train_success", "losses/x"]
    with pytest.raises(MetricKeyError, match="'mystery'.*charts/"):
        metric_key("mystery")
    path = tmp_path / "metrics.jsonl"
    with path.open("a") as fh:
        fh.write('{"global_step": 256, "success_recent": 0.5, "sps": 10.0, "mystery": 1}\n')  # an older, flat row
        with pytest.raises(MetricKeyError):
            write_metrics_row({"global_step": 512, "mystery": 1}, fh)  # a new short name must be given a namespace
        write_metrics_row({"global_step": 512, "success_recent": 0.75, "sps": 11.0}, fh)
    assert json.loads(path.read_text().splitlines()[-1]) == {"global_step": 512, "charts/success_recent": 0.75,
                                                              "time/sps": 11.0}
    assert metric_rows(path) == [{"global_step": 256, "charts/success_recent": 0.5, "time/sps": 10.0, "mystery": 1},
                                 {"global_step": 512, "charts/success_recent": 0.75, "time/sps": 11.0}]


# ---------------------------------------------------------------------------------------------- run-dir I/O
def test_a_checkpoint_of_several_files_is_committed_whole_or_not_at_all(tmp_path, monkeypatch):
    run = tmp_path
    for name in ("model.zip", "buffer.pkl", "log.npz"):
        (run / name).write_text("old")

    def stage() -> CheckpointFiles:
        files = CheckpointFiles(run)
        files.write(run / "model.zip", lambda tmp: tmp.write_text("new"))
        files.write(run / "buffer.pkl", lambda tmp: tmp.write_text("new"))
        files.remove(run / "log.npz")
        return files

    # killed while staging (before the journal): the old checkpoint is untouched, the half file ignored
    files = CheckpointFiles(run)
    files.write(run / "model.zip", lambda tmp: tmp.write_text("new"))
    (run / "buffer.tmp.pkl").write_text("ha")  # half of the next file
    recover_checkpoint(run)
    assert [(run / n).read_text() for n in ("model.zip", "buffer.pkl", "log.npz")] == ["old"] * 3
    # killed after the journal, between two moves: the next start finishes the commit
    real_replace = os.replace
    calls = []

    def killed_before_the_buffer_moves(src: Any, dst: Any) -> None:
        calls.append(dst)
        if len(calls) == 3:  # the journal's own move, the model's, then the buffer's: killed there
            raise KeyboardInterrupt
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", killed_before_the_buffer_moves)
    with pytest.raises(KeyboardInterrupt):
        stage().commit()
    monkeypatch.setattr(os, "replace", real_replace)
    assert (run / "model.zip").read_text() == "new" and (run / "buffer.pkl").read_text() == "old"  # mixed on disk
    assert (run / JOURNAL).exists()
    recover_checkpoint(run)
    assert (run / "model.zip").read_text() == (run / "buffer.pkl").read_text() == "new"
    assert not (run / "log.npz").exists() and not (run / JOURNAL).exists()
    recover_checkpoint(run)  # nothing to do: a no-op
    (run / JOURNAL).write_text("{not json")
    with pytest.raises(CheckpointError, match="journal.*delete it"):
        recover_checkpoint(run)


def test_atomic_write_never_leaves_half_a_file(tmp_path):
    path = tmp_path / "checkpoint.pt"
    atomic_write(path, lambda tmp: tmp.write_bytes(b"complete"))

    def dies_halfway(tmp: Path) -> None:
        tmp.write_bytes(b"half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, dies_halfway)
    assert path.read_bytes() == b"complete"
    atomic_write(path, lambda tmp: tmp.write_bytes(b"again"))  # the leftover temporary file is overwritten
    assert path.read_bytes() == b"again" and not (tmp_path / "checkpoint.tmp.pt").exists()


def test_truncate_metrics_drops_later_rows_and_a_torn_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"global_step": 256, "loss": NaN}\n{"global_step": 512}\n{"global_step": 768}\n{"global_st')
    assert [r["global_step"] for r in read_metrics(path)] == [256, 512, 768]
    truncate_metrics(path, 512)
    assert path.read_text() == '{"global_step": 256, "loss": NaN}\n{"global_step": 512}\n'  # kept rows: byte for byte
    truncate_metrics(path, 0)
    assert path.read_text() == ""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        truncate_metrics(tmp_path / "absent.jsonl", 10)  # no file: nothing to do
    assert not (tmp_path / "absent.jsonl").exists()


_WRITER = """
import sys
from pathlib import Path
from precondrl.agents.runio import CheckpointFiles, atomic_write
run = Path(sys.argv[1])
i = 0
while True:
    i += 1
    blob = i.to_bytes(4, "little") * 500_000  # 2 MB per file: SIGKILL lands inside writes too
    files = CheckpointFiles(run)
    files.write(run / "model.zip", lambda tmp: tmp.write_bytes(blob))
    files.write(run / "buffer.pkl", lambda tmp: tmp.write_bytes(blob))
    files.commit()
    atomic_write(run / "single.pt", lambda tmp: tmp.write_bytes(blob))
    (run / "progress").write_text(str(i))
"""


@pytest.mark.parametrize("delay", [0.05, 0.17, 0.31])
def test_a_real_sigkill_during_checkpoint_writes_leaves_a_whole_checkpoint(tmp_path, delay):
    proc = subprocess.Popen([sys.executable, "-c", _WRITER, str(tmp_path)])
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "progress").exists():  # at least one whole checkpoint, then somewhere in the next ones
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.005)
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    recover_checkpoint(tmp_path)  # what a resume does first

    def version(name: str) -> int:
        data = (tmp_path / name).read_bytes()
        assert len(data) == 2_000_000 and data == data[:4] * 500_000, f"{name}: half a file"
        return int.from_bytes(data[:4], "little")

    model, buffer, single = version("model.zip"), version("buffer.pkl"), version("single.pt")
    assert model == buffer  # one checkpoint, never a model with another step's buffer
    assert single in (model - 1, model)
    assert not (tmp_path / JOURNAL).exists()
