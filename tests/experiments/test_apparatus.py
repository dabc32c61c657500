"""Named training apparatus: ``precondrl train ENV --apparatus NAME`` and its record in ``config.json``."""

import json
from pathlib import Path

import pytest

from precondrl.cli import main
from precondrl.experiments.apparatus import APPARATUS, Apparatus, UnknownApparatusError, apparatus_of, get_apparatus
from precondrl.experiments.registry import agent_spec, get_domain
from precondrl.experiments.run_config import RunConfig
from precondrl.experiments.runs import train

ROOT = Path(__file__).resolve().parents[2]
FETCH = "fetch-pick-place"
TABLES = "deep-utd2-ln-ebp-rank"
RUN_SPECIFIC = {"total_steps", "seed", "checkpoint_every"}  # the budget, the seed, when files are written


def _fetch():
    try:
        return get_domain(FETCH)
    except ImportError as err:  # gymnasium-robotics is an extra
        pytest.skip(f"{FETCH}: {err}")


def test_unknown_apparatus_is_a_typed_error_listing_the_known_ones():
    with pytest.raises(UnknownApparatusError) as err:
        get_apparatus(FETCH, "deep-utd9")
    msg = str(err.value)
    assert "'deep-utd9'" in msg and all(a.name in msg for a in apparatus_of(FETCH))
    assert isinstance(err.value, ValueError)
    with pytest.raises(UnknownApparatusError, match="none"):
        get_apparatus("minigrid-om-1dlh", TABLES)


def test_unknown_apparatus_fails_before_anything_is_written(tmp_path, capsys):
    _fetch()
    out = tmp_path / "run"
    with pytest.raises(UnknownApparatusError):
        train(FETCH, "baseline", 200, 0, out, progress=False, apparatus="deep-utd9")
    assert not out.exists()
    rc = main(["train", FETCH, "--apparatus", "deep-utd9", "--steps", "200", "--out", str(out), "--no-progress"])
    assert rc == 2 and not out.exists()
    err = capsys.readouterr().err
    assert "'deep-utd9'" in err and TABLES in err


def test_the_tables_apparatus_is_the_committed_runs_agent_config():
    """benchmarks/results/fetch-pick-place/baseline-s0 trained with it: every key but the run's own is the same."""
    _fetch()
    committed = json.loads((ROOT / "benchmarks/results/fetch-pick-place/baseline-s0/config.json").read_text())
    app = get_apparatus(FETCH, TABLES)
    cfg = agent_spec(app.agent).config(committed["steps"], committed["seed"], app.overrides())
    assert committed["agent"] == app.agent
    mine = {k: v for k, v in cfg.items() if k not in RUN_SPECIFIC}
    theirs = {k: v for k, v in committed["agent_config"].items() if k not in RUN_SPECIFIC}
    assert json.dumps(mine) == json.dumps(theirs)  # same keys, order and values
    assert committed.get("env_config") is None and not app.env_options


@pytest.mark.parametrize("app", [a for apps in APPARATUS.values() for a in apps], ids=lambda a: a.name)
def test_every_apparatus_is_a_valid_config(app):
    dom = get_domain(app.env) if app.env != FETCH else _fetch()
    assert app.agent in dom.agents and app.description
    cfg = agent_spec(app.agent).config(1000, 0, app.overrides())
    assert all(cfg[k] == v for k, v in app.overrides().items())
    dom.env_kwargs(app.options() or None)


def test_explicit_keys_override_the_apparatus():
    app = get_apparatus(FETCH, TABLES)
    assert app.overrides({"random_eps": 0.1})["random_eps"] == 0.1
    assert app.overrides()["random_eps"] == 0.3  # the apparatus itself is unchanged
    wide = get_apparatus(FETCH, "deep-utd2-ln-wide")
    assert wide.options({"tau_reach": 0.05}) == {"tau_reach": 0.05, "tau_below": 0.03, "tau_above": 0.02}
    with pytest.raises(TypeError):
        app.agent_overrides["random_eps"] = 0.1  # type: ignore[index]
    assert isinstance(app, Apparatus) and app.overrides()["net_arch"] == [256, 256, 256]


def test_run_config_records_the_apparatus_and_reads_configs_without_it():
    old = json.loads((ROOT / "benchmarks/results/fetch-pick-place/baseline-s0/config.json").read_text())
    cfg = RunConfig.from_dict(old)
    assert cfg.apparatus is None and "apparatus" not in cfg.to_dict() and cfg.to_dict() == old
    named = RunConfig.from_dict({**old, "apparatus": TABLES})
    assert named.apparatus == TABLES and named.to_dict() == {**old, "apparatus": TABLES}
    assert list(named.to_dict())[-1] == "apparatus"


class _Stub:
    session_steps = 0

    def learn(self, run_dir=None, *, resume=False, progress=False):
        return []


def test_train_records_the_apparatus_and_its_keys(tmp_path, monkeypatch):
    """config.json holds the apparatus's keys under --set's and its name; a resume may not name another."""
    from precondrl.core.errors import PrecondError
    from precondrl.experiments import runs

    _fetch()
    monkeypatch.setattr(runs, "_build_agent", lambda config, eval_placement=None: _Stub())
    monkeypatch.setattr(runs, "raw_env_rate", lambda env_id, steps=None, seed=0: 1.0)
    out = train(FETCH, "se_targets", 200, 0, tmp_path / "run", progress=False, apparatus="deep-utd2-ln-wide",
                agent_overrides={"random_eps": 0.2}, env_config={"tau_above": 0.025})
    cfg = RunConfig.from_json(out)
    assert cfg.apparatus == "deep-utd2-ln-wide"
    assert cfg.agent_config["random_eps"] == 0.2 and cfg.agent_config["net_arch"] == [256, 256, 256]
    assert cfg.env_config == {"tau_reach": 0.04, "tau_below": 0.03, "tau_above": 0.025}
    assert json.loads((out / "config.json").read_text())["apparatus"] == "deep-utd2-ln-wide"
    with pytest.warns(UserWarning, match="no checkpoint yet"):  # the stub wrote none: the resume starts over
        train(FETCH, "se_targets", 200, 0, out, resume=True, progress=False, apparatus="deep-utd2-ln-wide")
    with pytest.raises(PrecondError, match="apparatus='deep-utd2-ln-wide'"):
        train(FETCH, "se_targets", 200, 0, out, resume=True, progress=False, apparatus=TABLES)
