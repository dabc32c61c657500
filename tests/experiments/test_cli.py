import json

import numpy as np
import pytest

pytest.importorskip("minigrid")

from toys import KeyDoorLine

from precondrl.cli import main
from precondrl.experiments.bench import overhead
from precondrl.experiments.runs import run_episodes
from precondrl.experiments.tables import collect_rows

ENV = "minigrid-om-1dlh"
TINY = ["--set", "n_envs=4", "n_steps=128", "epochs=1", "minibatches=2", "hidden=16", "rnd_hidden=16"]


def test_unknown_env_id_is_a_clear_error(capsys):
    assert main(["table", "atari-pong"]) == 2
    err = capsys.readouterr().err
    assert "unknown ENV 'atari-pong'" in err and "minigrid-om-1dlh" in err


def test_bn_command_draws(tmp_path, capsys):
    assert main(["bn", ENV, "--png", str(tmp_path / "bn.png"), "--dot", str(tmp_path / "bn.dot")]) == 0
    assert (tmp_path / "bn.png").stat().st_size > 1000
    assert "toggle_door" in (tmp_path / "bn.dot").read_text()


@pytest.mark.expensive
def test_train_eval_table_end_to_end(tmp_path, capsys):
    results = tmp_path / "results" / ENV
    for placement in ("se", "baseline"):
        out = results / f"{placement}-s0"
        assert main(["train", ENV, "--placement", placement, "--steps", "512", "--seed", "0", "--out", str(out),
                     "--no-progress", *TINY]) == 0
        assert main(["eval", str(out), "--episodes", "4"]) == 0
    assert main(["eval", str(results / "baseline-s0"), "--episodes", "4", "--placement", "sv"]) == 0
    sv = json.loads((results / "baseline-s0" / "eval_sv.json").read_text())["trace_counts"]
    base = json.loads((results / "baseline-s0" / "eval_baseline.json").read_text())["trace_counts"]
    assert base["illegal"] > 0 and sv["illegal"] == 0 and sv["redrawn"] > 0  # the untrained baseline's
    # illegal proposals are redrawn by SV's policy side, and counted
    run = results / "se-s0"
    meta = json.loads((run / "meta.json").read_text())
    assert meta["finished"] and meta["sessions"][0]["train_to_raw_ratio"] > 0
    assert {"git_commit", "versions"} <= set(meta["sessions"][0])
    ev = json.loads((run / "eval_se.json").read_text())
    assert ev["episodes"] == 4 and ev["max_steps"] == 576 and ev["trace_counts"]["illegal"] == 0
    assert (run / "trace_se.jsonl").exists() and (run / "tb").exists()
    capsys.readouterr()
    assert main(["table", ENV, "--json", "--results", str(tmp_path / "results")]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["method"] for r in rows} == {"baseline", "sv", "se"}
    for r in rows:
        assert {"method", "env_steps", "success_mean", "success_std", "norm_return", "n_seeds"} <= set(r)
        assert 0.0 <= r["success_mean"] <= 1.0 and r["n_seeds"] == 1
    assert main(["table", ENV, "--results", str(tmp_path / "results")]) == 0
    assert "98.2" in capsys.readouterr().out  # the paper's SE row is printed beside ours
    # an existing run is not overwritten; SV cannot be evaluated on an SE run
    assert main(["train", ENV, "--placement", "se", "--steps", "512", "--out", str(run), "--no-progress"]) == 2
    assert main(["eval", str(run), "--placement", "sv", "--episodes", "2"]) == 2
    # an evaluation under other domain options (here a NoisyBN's flips) records them; a bad one writes nothing
    base_run = results / "baseline-s0"
    before = (base_run / "eval_sv.json").read_text()
    assert json.loads(before)["env_config"] is None
    assert main(["eval", str(base_run), "--episodes", "2", "--placement", "sv", "--env-set", "bn_flip=0.2"]) == 2
    assert "bn_flip_p" in capsys.readouterr().err and (base_run / "eval_sv.json").read_text() == before
    assert main(["eval", str(base_run), "--episodes", "2", "--placement", "sv", "--env-set", "bn_flip_p=0.2"]) == 0
    assert json.loads((base_run / "eval_sv.json").read_text())["env_config"] == {"bn_flip_p": 0.2}
    assert json.loads((base_run / "config.json").read_text()).get("env_config") is None  # the run is unchanged


@pytest.mark.expensive
def test_resume_errors(tmp_path, capsys):
    assert main(["train", ENV, "--placement", "se", "--out", str(tmp_path / "none"), "--resume", "--no-progress"]) == 2
    assert "no config.json" in capsys.readouterr().err
    out = tmp_path / "r"
    assert main(["train", ENV, "--placement", "se", "--steps", "512", "--out", str(out), "--no-progress", *TINY]) == 0
    capsys.readouterr()
    resume = ["train", ENV, "--out", str(out), "--resume", "--no-progress"]
    # a resume continues the run as it was started: another budget, seed or placement is refused
    for other in (["--steps", "1024"], ["--seed", "3"], ["--placement", "baseline"], ["--set", "lr=0.1"]):
        assert main([*resume, *other]) == 2
        err = capsys.readouterr().err
        assert "--resume" in err and "--out elsewhere" in err, other
    assert main([*resume, "--set", "checkpoint_every=0"]) == 2
    assert "positive whole number" in capsys.readouterr().err
    (out / "checkpoint.pt").write_bytes(b"garbage")
    assert main([*resume, "--set", "checkpoint_every=7"]) == 2  # placement, seed and steps come from config.json
    assert "corrupt" in capsys.readouterr().err
    assert json.loads((out / "config.json").read_text())["agent_config"]["checkpoint_every"] == 7
    assert main(["eval", str(tmp_path / "nowhere")]) == 2


def test_bad_set_override(capsys):
    assert main(["train", ENV, "--set", "oops", "--no-progress"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err


def test_env_options_are_validated_and_recorded(tmp_path, capsys):
    assert main(["train", ENV, "--env-set", "hover=0.04", "--out", str(tmp_path / "a"), "--no-progress"]) == 2
    assert "the only one is bn_flip_p" in capsys.readouterr().err  # ObstructedMaze takes a NoisyBN flip probability only
    pytest.importorskip("gymnasium_robotics")
    assert main(["train", "fetch-pick-place", "--env-set", "hoover=0.04", "--out", str(tmp_path / "b"),
                 "--no-progress"]) == 2
    assert "FetchThresholds fields" in capsys.readouterr().err
    from precondrl.experiments.registry import get_domain

    kw = get_domain("fetch-pick-place").env_kwargs({"hover": 0.04})
    assert kw["thresholds"].hover == 0.04


def test_run_episodes_runs_exactly_n_seeded_episodes():
    res = run_episodes(lambda: KeyDoorLine(max_steps=10), lambda o, m, u: (u[:, 0] * 2).astype(int), 7, 0,
                       n_envs=3, t_max=10)
    assert res["episodes"] == 7 and len(res["success"]) == 7 and all(1 <= x <= 10 for x in res["lengths"])


def test_an_episode_does_not_depend_on_its_batch():
    """Each episode draws from its own seeded stream: the same lengths with 1, 3 or 16 envs."""
    def right_pickup_toggle(o, m, u):
        return 1 + (u[:, 0] * 3).astype(int)

    runs = [run_episodes(lambda: KeyDoorLine(max_steps=20), right_pickup_toggle, 9, 5, n_envs=n,
                         t_max=20)["lengths"] for n in (1, 3, 16)]
    assert runs[0] == runs[1] == runs[2] and len(set(runs[0])) > 1


def test_overhead_bench_reports_a_ratio():
    res = overhead(ENV, steps=300, repeats=2)
    assert res["raw_steps_per_s"] > 0 and res["se_steps_per_s"] > 0 and 0.2 < res["ratio_median"] < 5
    lo, hi = res["ratio_median_ci95"]
    assert lo <= res["ratio_median"] <= hi
    assert isinstance(res["cpu"], str) and res["cpu"]  # ratios are comparable on one CPU model only


def test_table_with_no_results_is_empty(tmp_path):
    assert collect_rows(ENV, tmp_path) == []


@pytest.mark.expensive
def test_demo_runs_end_to_end(tmp_path, capsys):
    from precondrl.experiments.demo import demo

    overrides = {"n_envs": 4, "n_steps": 128, "epochs": 1, "minibatches": 2, "hidden": 16, "rnd_hidden": 16}
    res = demo(steps=512, episodes=3, out=str(tmp_path / "demo"), agent_overrides=overrides)
    out = capsys.readouterr().out
    assert set(res) == {"se", "random_se", "random_raw"} and "trace summary" in out and "bn.png" in out
    assert (tmp_path / "demo" / "bn.png").exists() and (tmp_path / "demo" / "se-s0" / "trace_se.jsonl").exists()


@pytest.mark.expensive
def test_taxi_train_eval_table_and_route_plot(tmp_path, capsys):
    run = tmp_path / "results" / "astoria-taxi" / "se-s0"
    assert main(["train", "astoria-taxi", "--placement", "se", "--steps", "1500", "--out", str(run), "--no-progress",
                 "--set", 'graph="astoria-zone7"', "learning_starts=500", "log_every=500"]) == 0
    session = json.loads((run / "meta.json").read_text())["sessions"][0]
    assert session["env_steps"] >= 1500 and session["env_steps"] < 1500 + 16  # the trained steps, counted once
    capsys.readouterr()
    assert main(["eval", str(run), "--episodes", "20", "--env-set", "graph=astoria"]) == 2  # its protocol takes none
    assert "no --env-set" in capsys.readouterr().err and not list(run.glob("eval_*.json"))
    assert main(["eval", str(run), "--episodes", "20"]) == 0
    assert {p.name for p in run.glob("eval_*.json")} == {"eval_se.json", "eval_greedy.json", "eval_dijkstra.json"}
    assert json.loads((run / "eval_se.json").read_text())["trace"] == "trace_se.jsonl"
    assert main(["eval", str(run), "--episodes", "20", "--placement", "sv_visited"]) == 2  # another placement's
    assert main(["eval", str(run), "--episodes", "20", "--placement", "se_visited"]) == 0  # the variant, its weights
    visited = json.loads((run / "eval_se_visited.json").read_text())
    assert visited["avoid_revisits"] is True and visited["trace"] == "trace_se_visited.jsonl"
    assert main(["audit", str(run)]) == 0  # every traced pickup and dropoff re-checked, counts equal the eval's
    capsys.readouterr()
    assert main(["table", "astoria-taxi", "--json", "--results", str(tmp_path / "results")]) == 0
    rows = {r["method"]: r for r in json.loads(capsys.readouterr().out)}
    assert set(rows) == {"se", "se_visited", "greedy", "dijkstra"} and rows["dijkstra"]["spl"] == 1.0
    assert rows["se_visited"]["setting"] == "variant" and rows["se_visited"]["placement"] == "se"
    assert {"dijkstra_match", "path_ratio", "spl"} <= set(rows["se"])
    assert main(["plot", "astoria-taxi", "--run", str(run), "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 1000
    assert main(["train", "astoria-taxi", "--placement", "greedy", "--out", str(tmp_path / "g"), "--no-progress"]) == 2


FETCH_TINY = ["--set", "learning_starts=100", "batch_size=32", "net_arch=[32, 32]", "buffer_size=2000",
              "eval_every=200", "eval_episodes=1", "checkpoint_every=1000000000"]


@pytest.mark.expensive
@pytest.mark.parametrize("placement", ["sl", "sl_targets"])  # three balanced label rings; one uniform ring
def test_fetch_sl_resumes_its_head_and_its_metrics(tmp_path, capsys, placement):
    pytest.importorskip("gymnasium_robotics")
    import torch

    out = tmp_path / "sl"
    args = ["train", "fetch-pick-place", "--placement", placement, "--seed", "0", "--out", str(out), "--no-progress"]
    assert main([*args, "--steps", "300", *FETCH_TINY]) == 0
    first = torch.load(out / "sl_learner.pt", weights_only=False)
    assert first["steps"] == sum(first["labels"]["n"]) == 300  # one BN label per env step
    assert len(first["labels"]["n"]) == (3 if placement == "sl" else 1)
    config = json.loads((out / "config.json").read_text())  # as if a 400-step run had stopped at 300
    config["steps"] = config["agent_config"]["total_steps"] = 400
    (out / "config.json").write_text(json.dumps(config))
    assert main([*args, "--resume"]) == 0
    second = torch.load(out / "sl_learner.pt", weights_only=False)
    assert second["steps"] == 400  # online learning went on from the saved memory, not from a fresh head
    for x2, x1 in zip(second["labels"]["x"], first["labels"]["x"], strict=True):
        assert np.array_equal(x2[: len(x1)], x1)
    steps = [json.loads(line)["global_step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(set(steps))  # no row logged twice across the resume
    (out / "replay_buffer.pkl").unlink()
    (out / "replay_actions.npz").unlink(missing_ok=True)  # (none here: the resumed 400 steps wrapped its 300-slot buffer)
    capsys.readouterr()
    assert main([*args, "--resume"]) == 2
    assert "replay_buffer.pkl" in capsys.readouterr().err


def test_fetch_sl_refuses_several_training_envs(tmp_path, capsys):
    pytest.importorskip("gymnasium_robotics")
    assert main(["train", "fetch-pick-place", "--placement", "sl", "--steps", "300", "--out", str(tmp_path / "x"),
                 "--no-progress", *FETCH_TINY, "n_envs=2"]) == 2
    assert "n_envs=1" in capsys.readouterr().err


def test_repeated_set_flags_accumulate():
    from precondrl.cli import build_parser

    args = build_parser().parse_args(["train", ENV, "--set", "async_rollout=true", "--set", "checkpoint_every=100",
                                      "lr=0.1", "--env-set", "a=1", "--env-set", "b=2"])
    assert args.set == ["async_rollout=true", "checkpoint_every=100", "lr=0.1"] and args.env_set == ["a=1", "b=2"]


def test_bad_placement_or_agent_exits_2_before_anything_is_written(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default run directory (runs/ENV/...) is not made either
    for env, args, says in (("minigrid-om-1dlh", ["--placement", "bogus"], "unknown placement 'bogus'"),
                            ("minigrid-om-1dlh", ["--agent", "dqn"], "unknown agent 'dqn'"),
                            ("astoria-taxi", ["--placement", "greedy"], "'greedy' is a reference row")):
        assert main(["train", env, *args, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
        assert says in capsys.readouterr().err
        assert main(["train", env, *args, "--no-progress"]) == 2
        assert sorted(p.name for p in tmp_path.iterdir()) == [], env
