"""``precondrl config ENV [--agent A] [--apparatus NAME] [--json]``: an agent config's fields, types, defaults and docs.

The agents are the registry's (:data:`~precondrl.experiments.registry.AGENTS`, each module's
``SPEC``, :class:`~precondrl.agents.base.AgentSpec`): its config dataclass is what
``precondrl train ENV --set KEY=VALUE`` overrides and ``config.json`` records. The docs are the
configs' own attribute docstrings (the string literal under each field, as PEP 257 and Sphinx
autodoc read them), extracted from the dataclass source with :mod:`ast`: there is no second
table to keep in step. An agent whose module also defines ``FIXED_CONFIG`` (MaskablePPO's
hyper-parameters) has those listed too. The ENV's named apparatus
(:mod:`~precondrl.experiments.apparatus`) are listed; ``--apparatus NAME`` shows its values
beside the defaults.

Example:
    >>> from precondrl.experiments.config_doc import describe
    >>> d = describe("fetch-pick-place")  # doctest: +SKIP
    >>> d["agent"], d["fields"][0]["name"]  # doctest: +SKIP
    ('sac_her', 'total_steps')
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import importlib
import inspect
import json
import re
import sys
import textwrap
import typing
from collections.abc import Sequence
from typing import Any

from precondrl.core.errors import PrecondError
from precondrl.experiments.apparatus import Apparatus, apparatus_of, get_apparatus
from precondrl.experiments.registry import AGENTS, DOMAINS, UnknownAgentError, agent_spec, get_domain

__all__ = ["AGENTS", "UnknownAgentError", "add_config_parser", "attribute_docs", "config_class", "describe", "field_docs",
           "fixed_config", "format_text", "run_config", "train_flags"]

SET_SYNTAX = (
    "VALUE is read as JSON (1000, 3e-4, true, false, null, [256, 256], {{\"k\": 1}}, \"text\"); a VALUE that is not "
    "JSON is taken as a plain string{example}. Booleans are lowercase: True would be the string 'True'."
)


def config_class(agent: str) -> type[Any]:
    """The config dataclass of an agent (its ``SPEC``'s ``config_class``).

    Args:
        agent: one of :data:`~precondrl.experiments.registry.AGENTS`.

    Returns:
        The dataclass (its module is imported here).

    Raises:
        UnknownAgentError: ``agent`` is not in :data:`~precondrl.experiments.registry.AGENTS`.
    """
    cls: type[Any] = agent_spec(agent).config_class
    return cls


def train_flags(agent: str) -> dict[str, str]:
    """The config fields ``precondrl train`` fills from its own flags (``--set`` must not name them), mapped to the flag.

    Raises:
        UnknownAgentError: ``agent`` is not in :data:`~precondrl.experiments.registry.AGENTS`.
    """
    return dict(agent_spec(agent).train_fields)


def fixed_config(agent: str) -> Any | None:
    """The hyper-parameters an agent trains with whatever its config says (its module's ``FIXED_CONFIG``), or None.

    Raises:
        UnknownAgentError: ``agent`` is not in :data:`~precondrl.experiments.registry.AGENTS`.
    """
    agent_spec(agent)
    return getattr(importlib.import_module(AGENTS[agent]), "FIXED_CONFIG", None)


def attribute_docs(cls: type[Any]) -> dict[str, str]:
    """The attribute docstrings of a class's annotated fields, by name (base classes first, cleaned).

    An attribute docstring is a string literal statement right after the field's annotated assignment.

    Args:
        cls: a class whose source :func:`inspect.getsource` can read.

    Returns:
        ``{field: docstring}`` for the fields that have one.
    """
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object or not dataclasses.is_dataclass(klass):
            continue
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        node = next(n for n in tree.body if isinstance(n, ast.ClassDef))
        for stmt, nxt in zip(node.body, node.body[1:], strict=False):
            if (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and isinstance(nxt, ast.Expr)
                    and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
                docs[stmt.target.id] = inspect.cleandoc(nxt.value.value)
    return docs


def _type_name(tp: Any) -> str:
    if isinstance(tp, type) and not typing.get_args(tp):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _jsonable(value: Any) -> Any:
    """A default as ``config.json`` holds it (tuples as lists)."""
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def field_docs(cls: type[Any], train_flags: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """Every field of a config dataclass: name, type, default, doc, choices (a ``Literal``'s) and train flag.

    Args:
        cls: the config dataclass.
        train_flags: ``{field: flag}`` of the fields ``train`` sets from its own flags.

    Returns:
        One dict per field, in declaration order; ``default`` is JSON-ready, ``doc`` is ``""`` where
        the field has no attribute docstring.
    """
    hints = typing.get_type_hints(cls)
    docs = attribute_docs(cls)
    flags = train_flags or {}
    out = []
    for f in dataclasses.fields(cls):
        tp = hints.get(f.name, f.type)
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:  # pragma: no cover - every config field has a default
            default = None
        choices = list(typing.get_args(tp)) if typing.get_origin(tp) is typing.Literal else None
        out.append({"name": f.name, "type": _type_name(tp), "default": _jsonable(default), "doc": docs.get(f.name, ""),
                    "choices": choices, "train_flag": flags.get(f.name)})
    return out


def _apparatus_doc(app: Apparatus) -> dict[str, Any]:
    """An apparatus as JSON: name, description, agent, its ``--set`` keys and ``--env-set`` options."""
    return {"name": app.name, "description": app.description, "agent": app.agent,
            "agent_overrides": app.overrides(), "env_options": app.options()}


def describe(env: str, agent: str | None = None, apparatus: str | None = None) -> dict[str, Any]:
    """What ``precondrl config ENV [--agent A] [--apparatus NAME] --json`` prints.

    Args:
        env: a registered ENV id (:data:`~precondrl.experiments.registry.DOMAINS`).
        agent: an agent of :data:`~precondrl.experiments.registry.AGENTS` (default: the apparatus's, or the
            domain's, ``Domain.agent``).
        apparatus: one of the ENV's named apparatus: its values are given beside the defaults.

    Returns:
        ``env``, ``agent``, ``domain_agent``, ``config_class``, ``set_syntax``, ``resume_keys``, ``fields``
        (see :func:`field_docs`; with ``apparatus``, each field the apparatus sets has its ``apparatus_value``),
        ``apparatus`` (the ENV's, see :mod:`~precondrl.experiments.apparatus`), ``applied_apparatus`` (the
        chosen one, or None) and ``fixed`` (the agent's ``FIXED_CONFIG`` fields, or None).

    Raises:
        UnknownEnvError: ``env`` is not registered (the message lists the ids that are).
        UnknownAgentError: ``agent`` has no config (the message lists the agents).
        UnknownApparatusError: ``apparatus`` is not one of the ENV's, or configures another agent.
    """
    from precondrl.experiments.apparatus import UnknownApparatusError
    from precondrl.experiments.runs import RESUME_KEYS

    dom = get_domain(env)
    app = None if apparatus is None else get_apparatus(env, apparatus)
    chosen = agent or (app.agent if app is not None else dom.agent)
    if app is not None and app.agent != chosen:
        raise UnknownApparatusError(f"apparatus {app.name!r} configures {app.agent}, not {chosen}")
    cls = config_class(chosen)
    fields = field_docs(cls, train_flags(chosen))
    if app is not None:
        for f in fields:
            if f["name"] in app.agent_overrides:
                f["apparatus_value"] = app.overrides()[f["name"]]
    option = next((f for f in fields if f["choices"] and not f["train_flag"]), None)
    example = f" ({option['name']}={option['choices'][-1]})" if option else ""
    fixed = fixed_config(chosen)
    return {
        "env": env,
        "agent": chosen,
        "domain_agent": dom.agent,
        "config_class": f"{cls.__module__}.{cls.__qualname__}",
        "set_syntax": f"precondrl train {env} --set KEY=VALUE [KEY=VALUE ...] (repeatable). "
                      + SET_SYNTAX.format(example=example),
        "resume_keys": sorted(RESUME_KEYS),
        "fields": fields,
        "apparatus": [_apparatus_doc(a) for a in apparatus_of(env)],
        "applied_apparatus": None if app is None else _apparatus_doc(app),
        "fixed": None if fixed is None else {"config_class": f"{type(fixed).__module__}.{type(fixed).__qualname__}",
                                             "fields": field_docs(type(fixed))},
    }


_ROLE = re.compile(r":[a-z]+:`(~?)([^`]+)`")


def _plain(doc: str) -> str:
    """A docstring as terminal text: one paragraph, Sphinx roles and ````literal```` marks removed."""
    doc = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), doc)
    return " ".join(doc.replace("``", "").split())


def _wrap(text: str, width: int, indent: str = "") -> list[str]:
    return textwrap.wrap(text, width, initial_indent=indent, subsequent_indent=indent or "  ", break_on_hyphens=False)


def _field_lines(fields: list[dict[str, Any]], width: int) -> list[str]:
    """One entry per field: ``name: type = default`` (with its train flag or apparatus value) and its doc."""
    lines: list[str] = []
    for f in fields:
        flag = f"  [train {f['train_flag']}]" if f.get("train_flag") else ""
        if "apparatus_value" in f:
            flag += f"  [apparatus: {json.dumps(f['apparatus_value'])}]"
        lines += ["", f"{f['name']}: {f['type']} = {json.dumps(f['default'])}{flag}"]
        lines += _wrap(_plain(f["doc"]) or "(undocumented)", width, "    ")
    return lines


def _cli_value(value: Any) -> str:
    """A value as ``--set KEY=VALUE`` takes it (a string bare, anything else as compact JSON)."""
    return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))


def _apparatus_lines(desc: dict[str, Any], width: int) -> list[str]:
    """The ENV's named apparatus (one line each), or the chosen one's keys."""
    applied = desc.get("applied_apparatus")
    if applied is not None:
        keys = " ".join(f"{k}={_cli_value(v)}" for k, v in applied["agent_overrides"].items())
        opts = " ".join(f"{k}={_cli_value(v)}" for k, v in applied["env_options"].items())
        text = f"Apparatus {applied['name']} ({applied['description']}): --set {keys}" + (f"; --env-set {opts}" if opts else "")
        return _wrap(text + ". --set and --env-set keys given to train override its.", width)
    if not desc.get("apparatus"):
        return []
    lines = ["", *_wrap(f"Named apparatus (precondrl train {desc['env']} --apparatus NAME; "
                        f"precondrl config {desc['env']} --apparatus NAME shows its values):", width)]
    for app in desc["apparatus"]:
        lines += _wrap(f"{app['name']}: {app['description']}", width, "  ")
    return lines


def format_text(desc: dict[str, Any], width: int = 110) -> str:
    """The human-readable form of :func:`describe`'s result: a header, the ``--set`` syntax, one entry per field."""
    mine = "the domain's agent" if desc["agent"] == desc["domain_agent"] else f"the domain's agent is {desc['domain_agent']}"
    lines = [f"{desc['env']}: agent {desc['agent']} ({mine}), {desc['config_class']}, {len(desc['fields'])} fields", ""]
    flagged = [f"{f['name']} ({f['train_flag']})" for f in desc["fields"] if f["train_flag"]]
    notes = [f"Override: {desc['set_syntax']}"]
    if flagged:
        notes.append(f"Set by train's own flags, not --set (their defaults, not these, apply there): {', '.join(flagged)}.")
    notes.append(f"A resumed run (train --resume) takes only --set {', '.join(desc['resume_keys'])}.")
    for note in notes:
        lines += _wrap(note, width)
    lines += _apparatus_lines(desc, width)
    lines += _field_lines(desc["fields"], width)
    fixed = desc.get("fixed")
    if fixed:
        lines += ["", *_wrap(f"Fixed hyper-parameters ({fixed['config_class']}): {desc['agent']} trains with these "
                             "whatever its config above says (--set does not reach them).", width)]
        lines += _field_lines(fixed["fields"], width)
    return "\n".join(lines)


def add_config_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``config`` subcommand to ``precondrl``'s subparsers (``build_parser``'s ``sub``).

    Args:
        subparsers: the object ``ArgumentParser.add_subparsers`` returned.

    Returns:
        The ``config`` parser.
    """
    p: argparse.ArgumentParser = subparsers.add_parser(
        "config", help="list the agent config's fields with their types, defaults and docs (what train --set takes) and "
                       "the ENV's named apparatus (train --apparatus)")
    p.add_argument("env", help=f"one of {', '.join(DOMAINS)}")
    p.add_argument("--agent", default=None, metavar="AGENT",
                   help=f"one of {', '.join(AGENTS)} (default: the domain's agent)")
    p.add_argument("--apparatus", default=None, metavar="NAME",
                   help="one of the ENV's named apparatus (listed without it): its values beside the defaults")
    p.add_argument("--json", action="store_true", help="print the fields as JSON")
    return p


def run_config(args: argparse.Namespace) -> int:
    """Run ``precondrl config``: print the fields; 0, or 2 after a message on stderr for a bad ENV, agent or apparatus."""
    try:
        desc = describe(args.env, args.agent, getattr(args, "apparatus", None))
    except PrecondError as err:
        print(f"precondrl: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(desc, indent=1) if args.json else format_text(desc))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m precondrl.experiments.config_doc ENV [--agent A] [--apparatus NAME] [--json]`` (= ``precondrl config``)."""
    ap = argparse.ArgumentParser(prog="precondrl")
    add_config_parser(ap.add_subparsers(dest="cmd", required=True))
    return run_config(ap.parse_args(["config", *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    raise SystemExit(main())
