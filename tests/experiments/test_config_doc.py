"""``precondrl config``: every agent config field documented in place, listed with its type, default and doc."""

import argparse
import dataclasses
import json
import typing

import pytest

from precondrl.experiments.apparatus import UnknownApparatusError, apparatus_of
from precondrl.experiments.config_doc import (
    AGENTS,
    UnknownAgentError,
    add_config_parser,
    attribute_docs,
    config_class,
    describe,
    fixed_config,
    run_config,
    train_flags,
)
from precondrl.experiments.registry import DOMAINS, get_domain

EXPECTED_AGENT = {"minigrid-om-1dlh": "ppo_rnd", "fetch-pick-place": "sac_her", "astoria-taxi": "gnn_her"}


def _domain(env):
    try:
        return get_domain(env)
    except ImportError as err:  # a domain's optional simulator is missing here
        pytest.skip(f"{env}: {err}")


def _run(argv, capsys):
    ap = argparse.ArgumentParser(prog="precondrl")
    add_config_parser(ap.add_subparsers(dest="cmd", required=True))
    rc = run_config(ap.parse_args(["config", *argv]))
    out = capsys.readouterr()
    return rc, out.out, out.err


def _json_default(f):
    if f.default is not dataclasses.MISSING:
        value = f.default
    else:
        value = f.default_factory()
    return list(value) if isinstance(value, tuple) else value


def _documented_classes():
    """Every agent's config class and, where it has one, its fixed hyper-parameters' class (MaskablePPO's)."""
    out = [(agent, config_class(agent)) for agent in sorted(AGENTS)]
    return out + [(agent, type(fixed_config(agent))) for agent in sorted(AGENTS) if fixed_config(agent) is not None]


@pytest.mark.parametrize(("agent", "cls"), _documented_classes(), ids=lambda x: getattr(x, "__name__", x))
def test_every_config_field_has_a_docstring(agent, cls):
    """The guard that keeps the configs documented: a new field without an attribute docstring fails here."""
    docs = attribute_docs(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    missing = [n for n in names if not docs.get(n, "").strip()]
    assert not missing, f"{cls.__name__} fields without an attribute docstring: {missing}"
    assert set(docs) <= set(names)  # no docstring under something that is not a field
    if cls is config_class(agent):
        flags = train_flags(agent)
        assert set(flags) <= set(names)


def test_maskable_ppo_has_a_documented_fixed_config():
    assert "maskable_ppo" in AGENTS
    fixed = fixed_config("maskable_ppo")
    assert fixed is not None and dataclasses.is_dataclass(fixed)
    assert {"n_steps", "batch_size", "learning_rate", "gamma", "ent_coef"} <= {f.name for f in dataclasses.fields(fixed)}
    assert fixed_config("ppo_rnd") is None


@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_literal_options_are_validated_with_the_options_named(agent):
    cls = config_class(agent)
    hints = typing.get_type_hints(cls)
    literals = {n: typing.get_args(t) for n, t in hints.items() if typing.get_origin(t) is typing.Literal}
    if agent not in ("ppo_rnd", "maskable_ppo"):  # MaskablePPO's runs record PPO + RND's config
        assert literals  # the string options are Literal types
    for name, options in literals.items():
        assert getattr(cls(), name) in options
        with pytest.raises(ValueError) as err:  # GNNConfigError and SACHERConfig's ValueError alike
            cfg = cls(**{name: "bogus"})
            getattr(cfg, "validate", lambda: None)()
        msg = str(err.value)
        assert name in msg and "'bogus'" in msg and all(o in msg for o in options), msg


def test_vin_backup_literal_matches_goalvin():
    from precondrl.agents.goal_vin import VIN_BACKUPS, VinBackup

    assert typing.get_args(VinBackup) == VIN_BACKUPS


@pytest.mark.parametrize("env", DOMAINS)
def test_text_lists_every_field_with_its_default(env, capsys):
    dom = _domain(env)
    assert dom.agent == EXPECTED_AGENT[env]
    rc, out, _ = _run([env], capsys)
    assert rc == 0
    cls = config_class(dom.agent)
    assert cls.__name__ in out.splitlines()[0] and "--set KEY=VALUE" in out and "JSON" in out
    lines = out.splitlines()
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        head = f"{f.name}: "
        entry = [ln for ln in lines if ln.startswith(head)]
        assert len(entry) == 1, f"{f.name} is not listed once"
        assert f" = {json.dumps(_json_default(f))}" in entry[0]
        if typing.get_origin(hints[f.name]) is typing.Literal:
            assert "Literal[" in entry[0]
        doc_line = lines[lines.index(entry[0]) + 1]
        assert doc_line.startswith("    ") and doc_line.strip() not in ("", "(undocumented)")


@pytest.mark.parametrize("env", DOMAINS)
def test_json_has_the_same_fields_and_defaults(env, capsys):
    dom = _domain(env)
    rc, out, _ = _run([env, "--json"], capsys)
    assert rc == 0
    desc = json.loads(out)
    cls = config_class(dom.agent)
    assert desc["agent"] == dom.agent == desc["domain_agent"]
    assert desc["config_class"].endswith(cls.__name__)
    fields = desc["fields"]
    assert [f["name"] for f in fields] == [f.name for f in dataclasses.fields(cls)]
    defaults = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(cls()).items()}
    assert {f["name"]: f["default"] for f in fields} == defaults  # what config.json would hold
    assert all(f["doc"] and f["type"] for f in fields)
    for f in fields:  # each default, printed as JSON, is what --set KEY=VALUE parses back to
        assert json.loads(json.dumps(f["default"])) == f["default"]
        assert f["choices"] is None or f["default"] in f["choices"]
    assert {f["name"]: f["train_flag"] for f in fields if f["train_flag"]} == train_flags(dom.agent)
    assert "checkpoint_every" in desc["resume_keys"]


def test_agent_option_names_another_agents_config(capsys):
    _domain("astoria-taxi")
    rc, out, _ = _run(["astoria-taxi", "--agent", "sac_her", "--json"], capsys)
    assert rc == 0
    desc = json.loads(out)
    assert desc["agent"] == "sac_her" and desc["domain_agent"] == "gnn_her"
    assert "backend" in [f["name"] for f in desc["fields"]]


def test_unknown_env_or_agent_exits_nonzero_naming_the_options(capsys):
    rc, out, err = _run(["atari-pong"], capsys)
    assert rc != 0 and not out
    assert "atari-pong" in err and all(env in err for env in DOMAINS)
    _domain("astoria-taxi")
    rc, out, err = _run(["astoria-taxi", "--agent", "dqn"], capsys)
    assert rc != 0 and not out
    assert "'dqn'" in err and all(agent in err for agent in AGENTS)
    with pytest.raises(UnknownAgentError, match="ppo_rnd"):
        describe("astoria-taxi", "dqn")


def test_maskable_ppo_config_on_minigrid(capsys):
    _domain("minigrid-om-1dlh")
    rc, out, _ = _run(["minigrid-om-1dlh", "--agent", "maskable_ppo"], capsys)
    assert rc == 0
    assert out.splitlines()[0].startswith("minigrid-om-1dlh: agent maskable_ppo (the domain's agent is ppo_rnd)")
    assert "Fixed hyper-parameters" in out and "MaskablePPOConfig" in out
    fixed = fixed_config("maskable_ppo")
    for f in dataclasses.fields(fixed):
        assert f"{f.name}: {f.type} = {json.dumps(getattr(fixed, f.name))}" in out.splitlines()
    rc, out, _ = _run(["minigrid-om-1dlh", "--agent", "maskable_ppo", "--json"], capsys)
    desc = json.loads(out)
    assert desc["fixed"]["config_class"].endswith("MaskablePPOConfig")
    assert {f["name"]: f["default"] for f in desc["fixed"]["fields"]} == dataclasses.asdict(fixed)


def test_config_lists_the_envs_apparatus_and_shows_one(capsys):
    _domain("fetch-pick-place")
    rc, out, _ = _run(["fetch-pick-place"], capsys)
    assert rc == 0
    names = [a.name for a in apparatus_of("fetch-pick-place")]
    assert "deep-utd2-ln-ebp-rank" in names
    assert all(any(line.startswith(f"  {n}: ") for line in out.splitlines()) for n in names)
    rc, out, _ = _run(["fetch-pick-place", "--apparatus", "deep-utd2-ln-ebp-rank", "--json"], capsys)
    assert rc == 0
    desc = json.loads(out)
    assert desc["applied_apparatus"]["name"] == "deep-utd2-ln-ebp-rank"
    values = {f["name"]: f["apparatus_value"] for f in desc["fields"] if "apparatus_value" in f}
    assert values == desc["applied_apparatus"]["agent_overrides"]
    assert values["net_arch"] == [256, 256, 256] and values["her_priority"] == "energy_rank"
    rc, out, _ = _run(["fetch-pick-place", "--apparatus", "deep-utd2-ln-ebp-rank"], capsys)
    assert "net_arch: tuple[int, ...] = [256, 256]  [apparatus: [256, 256, 256]]" in out.splitlines()
    rc, out, err = _run(["fetch-pick-place", "--apparatus", "nope"], capsys)
    assert rc == 2 and not out and "'nope'" in err and "deep-utd2-ln-ebp-rank" in err
    with pytest.raises(UnknownApparatusError, match="configures sac_her"):
        describe("fetch-pick-place", "ppo_rnd", "deep-utd2-ln-ebp-rank")


@dataclasses.dataclass
class _Toy:
    documented: int = 1
    """A field's attribute docstring."""
    bare: str = "x"  # a comment is not a docstring
    after: float = 0.5
    """Indented
    over two lines."""


def test_attribute_docs_reads_the_string_under_each_field():
    assert attribute_docs(_Toy) == {"documented": "A field's attribute docstring.", "after": "Indented\nover two lines."}
