"""``precondrl config``: every agent config field documented in place, listed with its type, default and doc."""

import argparse
import dataclasses
import json
import typing

import pytest

from precondrl.experiments.config_doc import (
    AGENTS,
    TRAIN_FLAGS,
    UnknownAgentError,
    add_config_parser,
    attribute_docs,
    config_class,
    describe,
    run_config,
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


@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_every_config_field_has_a_docstring(agent):
    """The guard that keeps the configs documented: a new field without an attribute docstring fails here."""
    cls = config_class(agent)
    docs = attribute_docs(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    missing = [n for n in names if not docs.get(n, "").strip()]
    assert not missing, f"{cls.__name__} fields without an attribute docstring: {missing}"
    assert set(docs) <= set(names)  # no docstring under something that is not a field
    flags = TRAIN_FLAGS[agent]
    assert set(flags) <= set(names)


@pytest.mark.parametrize("agent", sorted(AGENTS))
def test_literal_options_are_validated_with_the_options_named(agent):
    cls = config_class(agent)
    hints = typing.get_type_hints(cls)
    literals = {n: typing.get_args(t) for n, t in hints.items() if typing.get_origin(t) is typing.Literal}
    if agent != "ppo_rnd":
        assert literals  # the string options are Literal types
    for name, options in literals.items():
        assert getattr(cls(), name) in options
        with pytest.raises(ValueError) as err:  # GNNConfigError and SACHERConfig's ValueError alike
            cfg = cls(**{name: "bogus"})
            getattr(cfg, "validate", lambda: None)()
        msg = str(err.value)
        assert name in msg and "'bogus'" in msg and all(o in msg for o in options), msg


def test_vin_backup_literal_matches_goalvin():
    from precondrl.agents.gnn import VIN_BACKUPS, VinBackup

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
    assert {f["name"]: f["train_flag"] for f in fields if f["train_flag"]} == TRAIN_FLAGS[dom.agent]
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
