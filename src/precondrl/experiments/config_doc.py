"""``precondrl config ENV [--agent A] [--json]``: every field of an agent's config, its type, default and doc.

The docs are the configs' own attribute docstrings (the string literal under each field, as PEP 257
and Sphinx autodoc read them), extracted from the dataclass source with :mod:`ast`: there is no
second table to keep in step. The same fields are what ``precondrl train ENV --set KEY=VALUE``
overrides.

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
from precondrl.experiments.registry import DOMAINS, get_domain

__all__ = ["AGENTS", "TRAIN_FLAGS", "UnknownAgentError", "add_config_parser", "attribute_docs", "config_class", "describe",
           "field_docs", "format_text", "run_config"]

AGENTS: dict[str, tuple[str, str]] = {
    "ppo_rnd": ("precondrl.agents.ppo_rnd", "PPORNDConfig"),
    "sac_her": ("precondrl.agents.sac_her", "SACHERConfig"),
    "gnn_her": ("precondrl.agents.gnn", "GNNHERConfig"),
}
"""Agent name (``Domain.agent``) -> (module, config dataclass); imported only when asked for."""

TRAIN_FLAGS: dict[str, dict[str, str]] = {
    "ppo_rnd": {"total_steps": "--steps", "seed": "--seed"},
    "sac_her": {"total_steps": "--steps", "seed": "--seed"},
    "gnn_her": {"placement": "--placement", "steps": "--steps", "seed": "--seed"},
}
"""Fields ``precondrl train`` fills from its own flags (``--set`` must not name them)."""

SET_SYNTAX = (
    "VALUE is read as JSON (1000, 3e-4, true, false, null, [256, 256], {{\"k\": 1}}, \"text\"); a VALUE that is not "
    "JSON is taken as a plain string{example}. Booleans are lowercase: True would be the string 'True'."
)


class UnknownAgentError(PrecondError, ValueError):
    """An agent name with no config (the message lists the ones there are)."""


def config_class(agent: str) -> type[Any]:
    """The config dataclass of an agent.

    Args:
        agent: one of :data:`AGENTS` (``ppo_rnd``, ``sac_her``, ``gnn_her``).

    Returns:
        The dataclass (its module is imported here).

    Raises:
        UnknownAgentError: ``agent`` is not in :data:`AGENTS`.
    """
    if agent not in AGENTS:
        raise UnknownAgentError(f"unknown agent {agent!r}; available: {', '.join(AGENTS)}")
    module, name = AGENTS[agent]
    cls: type[Any] = getattr(importlib.import_module(module), name)
    return cls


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


def describe(env: str, agent: str | None = None) -> dict[str, Any]:
    """What ``precondrl config ENV [--agent A] --json`` prints.

    Args:
        env: a registered ENV id (:data:`~precondrl.experiments.registry.DOMAINS`).
        agent: an agent of :data:`AGENTS` (default: the domain's, ``Domain.agent``).

    Returns:
        ``env``, ``agent``, ``domain_agent``, ``config_class``, ``set_syntax``, ``resume_keys`` and ``fields``
        (see :func:`field_docs`).

    Raises:
        UnknownEnvError: ``env`` is not registered (the message lists the ids that are).
        UnknownAgentError: ``agent`` has no config (the message lists the agents).
    """
    from precondrl.experiments.runs import RESUME_KEYS

    dom = get_domain(env)
    chosen = dom.agent if agent is None else agent
    cls = config_class(chosen)
    fields = field_docs(cls, TRAIN_FLAGS.get(chosen))
    option = next((f for f in fields if f["choices"] and not f["train_flag"]), None)
    example = f" ({option['name']}={option['choices'][-1]})" if option else ""
    return {
        "env": env,
        "agent": chosen,
        "domain_agent": dom.agent,
        "config_class": f"{cls.__module__}.{cls.__qualname__}",
        "set_syntax": f"precondrl train {env} --set KEY=VALUE [KEY=VALUE ...] (repeatable). "
                      + SET_SYNTAX.format(example=example),
        "resume_keys": sorted(RESUME_KEYS),
        "fields": fields,
    }


_ROLE = re.compile(r":[a-z]+:`(~?)([^`]+)`")


def _plain(doc: str) -> str:
    """A docstring as terminal text: one paragraph, Sphinx roles and ````literal```` marks removed."""
    doc = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), doc)
    return " ".join(doc.replace("``", "").split())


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
        lines += textwrap.wrap(note, width, subsequent_indent="  ", break_on_hyphens=False)
    for f in desc["fields"]:
        flag = f"  [train {f['train_flag']}]" if f["train_flag"] else ""
        lines += ["", f"{f['name']}: {f['type']} = {json.dumps(f['default'])}{flag}"]
        doc = _plain(f["doc"]) or "(undocumented)"
        lines += textwrap.wrap(doc, width, initial_indent="    ", subsequent_indent="    ", break_on_hyphens=False)
    return "\n".join(lines)


def add_config_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``config`` subcommand to ``precondrl``'s subparsers (``build_parser``'s ``sub``).

    Args:
        subparsers: the object ``ArgumentParser.add_subparsers`` returned.

    Returns:
        The ``config`` parser.
    """
    p: argparse.ArgumentParser = subparsers.add_parser(
        "config", help="list the agent config's fields with their types, defaults and docs (what train --set takes)")
    p.add_argument("env", help=f"one of {', '.join(DOMAINS)}")
    p.add_argument("--agent", default=None, metavar="AGENT",
                   help=f"one of {', '.join(AGENTS)} (default: the domain's agent)")
    p.add_argument("--json", action="store_true", help="print the fields as JSON")
    return p


def run_config(args: argparse.Namespace) -> int:
    """Run ``precondrl config``: print the fields; 0, or 2 after a message on stderr for a bad ENV or agent."""
    try:
        desc = describe(args.env, args.agent)
    except PrecondError as err:
        print(f"precondrl: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(desc, indent=1) if args.json else format_text(desc))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m precondrl.experiments.config_doc ENV [--agent A] [--json]`` (the same as ``precondrl config``)."""
    ap = argparse.ArgumentParser(prog="precondrl")
    add_config_parser(ap.add_subparsers(dest="cmd", required=True))
    return run_config(ap.parse_args(["config", *(sys.argv[1:] if argv is None else argv)]))


if __name__ == "__main__":
    raise SystemExit(main())
