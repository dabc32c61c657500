r"""Audit recorded traces: re-check every event's rule from its own recorded values.

A trace (``trace_<placement>.jsonl``, gzipped or not; see :mod:`precondrl.core.trace`) records,
for each structural firing, block and override, the rules it concerned (``rules``: name -> text)
and every predicate and subgoal value the decision was made on (``values``). :func:`audit_trace`
parses each rule text again with the BN's own parser (:func:`~precondrl.core.rules.parse_rule`),
evaluates it on the recorded values and checks that the event is what its kind says:

* ``fired`` / ``autofired``: every structural action in ``structural`` was legal (``legal`` is
  True); one that was not is an **illegal firing**;
* ``illegal``: every action in ``structural`` was illegal (``legal`` False): an illegal firing too;
* ``blocked``: every action in ``blocked`` was illegal (a block of a legal action is a violation);
* ``ambiguous``: every candidate in ``structural`` was legal;
* an ``autofired`` event with ``blocked`` names: those were illegal.

SV and SE must never fire an illegal action: in a trace of an SV or SE placement
(``sv``, ``sv_block``, ``se``, ``se_targets``, ``sv_visited``, ``se_visited``; or events whose ``placement``
is ``sv``/``se``) an illegal firing is a violation. SL's (``sl``, ``sl_targets``, ``sl_visited``) and the
unguarded runs' (``baseline``, ``maskable_ppo``) illegal firings are counted. Any disagreement between
what an event records (its ``kind`` and ``legal``) and what its own values give is a violation, as is
a malformed line.

The event counts are recomputed as the wrappers count them (one per event kind, plus one
``blocked`` for each event that replaced a blocked proposal) and compared with
``trace_counts`` of the ``eval_<placement>.json`` beside the trace.

Compound actions (Fetch): a slot firing is traced when it starts, and the slot gate
(:class:`~precondrl.placements.compound.SlotGate`) starts one only where the rule *or* the slot's
``hold`` condition holds (``SlotGate.grounded``; the grasp window only extends a firing). The
trace records the rule text only, so the audit needs each compound action's ``hold`` text: pass
``holds={"grasp": "holding"}``, or let :func:`audit_path` read the ENV id from the run's
``config.json`` and take it from the domain's ``make_slot()`` (imported lazily; its hold does not
depend on thresholds). An SL compound firing recorded legal while neither its rule nor its hold
held was legal through the window, which the trace cannot re-check: it is counted as
``window_only``, not as a violation. Compound events are recognised by their list-valued actions.

Example:
    >>> import json, os, tempfile
    >>> d = tempfile.mkdtemp(); p = os.path.join(d, "trace_se.jsonl")
    >>> ev = {"step": 0, "episode": 0, "placement": "se", "kind": "autofired", "policy_action": 0,
    ...       "executed_action": 2, "structural": ["grab"], "legal": True, "rules": {"grab": "near & ~done"},
    ...       "values": {"near": True, "done": False}, "active_subgoal": "done", "blocked": []}
    >>> _ = open(p, "w").write(json.dumps(ev) + "\n")
    >>> a = audit_trace(p)
    >>> a.ok, a.counts["autofired"], a.illegal_firings
    (True, 1, 0)
"""

from __future__ import annotations

import gzip
import importlib
import json
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from precondrl.core.errors import PrecondError, RuleSyntaxError
from precondrl.core.rules import Rule, parse_rule
from precondrl.core.trace import EVENT_KINDS

__all__ = ["AuditError", "AuditReport", "TraceAudit", "Violation", "audit_path", "audit_trace", "slot_holds"]

# file placement -> the guarantee's placement
GUARDED = {"sv": "sv", "sv_block": "sv", "se": "se", "se_targets": "se", "sv_visited": "sv", "se_visited": "se"}
LEARNED = ("sl", "sl_targets", "sl_visited")
_TRACE_NAME = re.compile(r"^trace_(?P<placement>.+?)\.jsonl(\.gz)?$")
#: compound domains: ENV id -> the module whose ``make_slot()`` gives the slot spec (imported only when needed)
COMPOUND_SLOTS: dict[str, str] = {"fetch-pick-place": "precondrl.domains.fetch"}
MAX_LISTED = 20  # violations kept per trace (all are counted)


class AuditError(PrecondError, ValueError):
    """An audit cannot run as asked (no trace there, or a compound trace without its slot's hold rule)."""


@dataclass(frozen=True)
class Violation:
    """One broken guarantee or inconsistent line (``line`` 1-based; 0 for the eval file)."""

    line: int
    message: str


@dataclass(frozen=True)
class TraceAudit:
    """The audit of one trace file (see the module docstring)."""

    path: str
    placement: str | None  # from the file name, trace_<placement>.jsonl
    events: int
    counts: dict[str, int]
    illegal_firings: int  # firings whose recomputed rule (or compound hold) was false
    illegal_by_placement: dict[str, int]  # the same, by the events' own placement
    window_only: int  # SL compound firings legal only through the slot's window (not re-checkable)
    eval_file: str | None
    eval_counts: dict[str, int] | None
    counts_match: bool | None  # None: no eval file beside the trace
    n_violations: int
    violations: tuple[Violation, ...] = field(default=())  # the first MAX_LISTED

    @property
    def guarded(self) -> bool:
        """Whether this is an SV or SE trace (0 illegal firings is a guarantee)."""
        return self.placement in GUARDED

    @property
    def ok(self) -> bool:
        """Whether the trace has no violation."""
        return self.n_violations == 0


@dataclass(frozen=True)
class AuditReport:
    """The audit of several traces; :attr:`ok` when none has a violation."""

    traces: tuple[TraceAudit, ...]
    evals_without_trace: tuple[str, ...] = ()

    @property
    def ok(self) -> bool:
        """Whether no trace has a violation."""
        return all(t.ok for t in self.traces)

    @property
    def exit_code(self) -> int:
        """The CLI's exit status: 0 when :attr:`ok`, else 1."""
        return 0 if self.ok else 1

    def totals(self) -> dict[str, int]:
        """Events, violations and illegal firings summed over the traces, by role."""
        def role(t: TraceAudit) -> str:
            if t.placement in GUARDED:
                return GUARDED[t.placement]
            return "sl" if t.placement in LEARNED else "unguarded"

        out = {"traces": len(self.traces), "events": sum(t.events for t in self.traces),
               "violations": sum(t.n_violations for t in self.traces),
               "counts_checked": sum(t.counts_match is not None for t in self.traces),
               "counts_mismatched": sum(t.counts_match is False for t in self.traces)}
        for r in ("sv", "se", "sl", "unguarded"):
            out[f"{r}_traces"] = sum(role(t) == r for t in self.traces)
            out[f"{r}_illegal_firings"] = sum(t.illegal_firings for t in self.traces if role(t) == r)
        out["sl_window_only"] = sum(t.window_only for t in self.traces)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON-able data (``precondrl audit --json``): ok, totals, each trace's audit."""
        return {"ok": self.ok, "totals": self.totals(), "traces": [asdict(t) for t in self.traces],
                "evals_without_trace": list(self.evals_without_trace)}

    def format_text(self) -> str:
        """The report as text: a line per trace, its listed violations, then the totals."""
        lines = []
        for t in self.traces:
            match = {None: "no eval file", True: "counts match eval", False: "COUNTS DIFFER from eval"}[t.counts_match]
            lines.append(f"{'ok  ' if t.ok else 'FAIL'} {t.path}: {t.events} events "
                         f"({', '.join(f'{k} {v}' for k, v in t.counts.items() if v)}), "
                         f"{t.illegal_firings} illegal firing(s), {match}"
                         + (f", {t.window_only} window-only" if t.window_only else "")
                         + (f", {t.n_violations} violation(s)" if t.n_violations else ""))
            lines += [f"     line {v.line}: {v.message}" for v in t.violations]
        for e in self.evals_without_trace:
            lines.append(f"note {e}: no trace beside it (not audited)")
        s = self.totals()
        lines.append(f"{s['traces']} traces, {s['events']} events: SV {s['sv_illegal_firings']} and SE "
                     f"{s['se_illegal_firings']} illegal firings ({s['sv_traces']} SV, {s['se_traces']} SE traces), "
                     f"SL {s['sl_illegal_firings']} ({s['sl_traces']} traces), unguarded {s['unguarded_illegal_firings']} "
                     f"({s['unguarded_traces']} traces); counts checked against {s['counts_checked']} eval files, "
                     f"{s['counts_mismatched']} differ; {s['violations']} violation(s): "
                     + ("OK" if self.ok else "FAIL"))
        return "\n".join(lines)


def slot_holds(env_id: str | None) -> dict[str, str]:
    """``{structural action: hold rule}`` of a compound domain's slot, ``{}`` for a discrete one.

    Example:
        >>> slot_holds("minigrid-om-1dlh")
        {}
    """
    module = COMPOUND_SLOTS.get(env_id or "")
    if module is None:
        return {}
    slot = importlib.import_module(module).make_slot()
    return {slot.structural: str(slot.hold)}


def trace_lines(path: Path) -> Iterator[str]:
    """The lines of a JSON Lines trace, gzipped (``.gz``) or not."""
    if path.suffix == ".gz":
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            yield from fh
    else:
        with path.open(encoding="utf-8") as fh:
            yield from fh


def _placement_of(path: Path) -> str | None:
    m = _TRACE_NAME.match(path.name)
    return m.group("placement") if m else None


class _Rules:
    """Parsed rules by text (a trace repeats a handful of texts thousands of times)."""

    def __init__(self) -> None:
        self._cache: dict[str, Rule] = {}

    def get(self, text: str) -> Rule:
        """The parsed rule of ``text``."""
        rule = self._cache.get(text)
        if rule is None:
            rule = self._cache[text] = parse_rule(text)
        return rule


def audit_trace(path: str | Path, *, holds: Mapping[str, str] | None = None, eval_path: str | Path | None = None,
                placement: str | None = None) -> TraceAudit:
    """Audit one trace file (see the module docstring).

    Args:
        path: ``trace_<placement>.jsonl`` or ``.jsonl.gz``.
        holds: compound actions' hold rules, ``{"grasp": "holding"}``; needed for compound traces.
        eval_path: the eval file whose ``trace_counts`` must equal the trace's (default: the
            ``eval_<placement>.json`` beside the trace, if any).
        placement: overrides the placement read from the file name.

    Raises:
        AuditError: the file does not exist, or a compound event names an action without a hold rule.
    """
    p = Path(path)
    if not p.is_file():
        raise AuditError(f"no trace at {str(p)!r}; pass a trace_<placement>.jsonl[.gz] file or a run directory")
    placement = placement or _placement_of(p)
    ctx = _Context(p, placement, GUARDED.get(placement or ""), dict(holds or {}), _Rules())
    tally = _Tally()
    for n, text in enumerate(trace_lines(p), start=1):
        if not text.strip():
            continue
        tally.events += 1
        _audit_event(n, text, ctx, tally)
    ev_file, eval_counts, match = _check_eval_file(p, eval_path, ctx, tally)
    return TraceAudit(path=str(p), placement=placement, events=tally.events, counts=tally.counts,
                      illegal_firings=sum(tally.illegal_by.values()), illegal_by_placement=tally.illegal_by,
                      window_only=tally.window_only, eval_file=None if ev_file is None else str(ev_file),
                      eval_counts=eval_counts, counts_match=match, n_violations=tally.n_viol,
                      violations=tuple(tally.violations))


@dataclass(frozen=True)
class _Context:
    """What :func:`audit_trace` audits every event of one trace against."""

    path: Path
    placement: str | None
    guard: str | None  # "sv" or "se" for a guarded placement's trace, else None
    holds: dict[str, str]
    rules: _Rules


class _Tally:
    """What :func:`audit_trace` accumulates over the lines of one trace."""

    def __init__(self) -> None:
        self.counts = dict.fromkeys(EVENT_KINDS, 0)
        self.illegal_by: dict[str, int] = {}
        self.violations: list[Violation] = []
        self.n_viol = 0
        self.window_only = 0
        self.events = 0

    def bad(self, line: int, msg: str) -> None:
        """Count a violation at ``line`` (0: the eval file), listing the first :data:`MAX_LISTED`."""
        self.n_viol += 1
        if len(self.violations) < MAX_LISTED:
            self.violations.append(Violation(line, msg))


def _audit_event(n: int, text: str, ctx: _Context, tally: _Tally) -> None:
    """Audit the event on line ``n``: parse it, count its kind, re-check its rules."""
    try:
        e = json.loads(text)
        kind, names, blocked = e["kind"], list(e["structural"]), list(e.get("blocked", []))
        texts, values, recorded, where = dict(e["rules"]), dict(e["values"]), e["legal"], str(e["placement"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
        tally.bad(n, f"malformed event ({type(err).__name__}: {err}); an event needs kind, structural, rules, values, "
                     "legal and placement")
        return
    if kind not in EVENT_KINDS:
        tally.bad(n, f"unknown kind {kind!r} (kinds are {', '.join(EVENT_KINDS)})")
        return
    tally.counts[kind] += 1
    if blocked and kind != "blocked":
        tally.counts["blocked"] += 1
    if ctx.guard is not None and where != ctx.guard:
        tally.bad(n, f"an event of placement {where!r} in a {ctx.placement} trace (expected {ctx.guard!r})")
    compound = isinstance(e.get("policy_action"), list)
    legal = _legality(n, kind, names + blocked, texts, values, compound, ctx, tally)
    if legal is None:
        return
    if kind in ("fired", "autofired", "illegal"):
        _check_firing(n, kind, names, texts, recorded, where, legal, compound, ctx, tally)
    elif kind == "blocked":
        wrong = [x for x in blocked or names if legal[x]]
        if wrong:
            tally.bad(n, f"blocked {wrong}, whose rule held on the recorded values")
    elif kind == "ambiguous":
        wrong = [x for x in names if not legal[x]]
        if wrong:
            tally.bad(n, f"ambiguous between {names}, but {wrong} were illegal on the recorded values")
    if blocked and kind == "autofired":
        wrong = [x for x in blocked if legal[x]]
        if wrong:
            tally.bad(n, f"blocked {wrong} (replaced by an auto-firing), whose rule held on the recorded values")


def _legality(n: int, kind: str, names: list[str], texts: dict[str, str], values: dict[str, bool], compound: bool,
              ctx: _Context, tally: _Tally) -> dict[str, bool] | None:
    """Each named action's rule (or hold, for a compound one) on the recorded values; None if one cannot be read.

    Raises:
        AuditError: a compound action without a hold rule.
    """
    legal: dict[str, bool] = {}
    ok = True
    for name in dict.fromkeys(names):
        if name not in texts:
            tally.bad(n, f"{kind} event names {name!r} but records no rule for it")
            ok = False
            continue
        try:
            rule = ctx.rules.get(texts[name])
            value = rule.evaluate(values)
            if compound:
                if name not in ctx.holds:
                    raise AuditError(
                        f"{str(ctx.path)!r} line {n}: {name!r} is a compound (slot) action, and a slot firing is legal "
                        f"where its rule or its hold condition holds, but no hold rule is known for it: pass "
                        f"holds={{{name!r}: '...'}} (--hold {name}=RULE), or keep the run's config.json beside the "
                        "trace so that the domain's slot is looked up")
                held = ctx.rules.get(ctx.holds[name]).evaluate(values)
                value = value or held
        except RuleSyntaxError as err:
            tally.bad(n, f"rule of {name!r} does not parse: {err}")
            ok = False
            continue
        except KeyError as err:
            tally.bad(n, f"rule of {name!r} reads {err.args[0]!r}, which the event's values do not record")
            ok = False
            continue
        legal[name] = value
    return legal if ok else None


def _check_firing(n: int, kind: str, names: list[str], texts: dict[str, str], recorded: Any, where: str,
                  legal: dict[str, bool], compound: bool, ctx: _Context, tally: _Tally) -> None:
    """A ``fired``/``autofired``/``illegal`` event: its kind and ``legal`` agree with its rules; count illegal firings."""
    wrong = [x for x in names if not legal[x]]
    if kind == "illegal" and not wrong:
        tally.bad(n, f"recorded as an illegal firing of {names}, but its rule held on the recorded values")
    if kind != "illegal" and wrong:
        if compound and ctx.placement in LEARNED + ("baseline",) and recorded is True:
            tally.window_only += 1  # legal through the slot window, which the trace does not record
            wrong = []
        else:
            tally.bad(n, f"{kind} {wrong} with rule(s) false on the recorded values "
                         f"({'; '.join(f'{x}: {texts[x]!r}' for x in wrong)})")
    if wrong:
        tally.illegal_by[where] = tally.illegal_by.get(where, 0) + 1
        if (ctx.guard is not None or where in ("sv", "se")) and kind == "illegal":
            tally.bad(n, f"an illegal firing of {wrong} under {where.upper()}, which never fires an illegal action")
    expect = kind != "illegal"
    if recorded is not expect:
        tally.bad(n, f"{kind} event records legal={recorded!r}; its kind means legal={expect}")


def _check_eval_file(p: Path, eval_path: str | Path | None, ctx: _Context,
                     tally: _Tally) -> tuple[Path | None, dict[str, int] | None, bool | None]:
    """The eval file compared (or None), its ``trace_counts`` and whether they equal the trace's counts."""
    ev_file: Path | None
    if eval_path is not None:
        ev_file = Path(eval_path)
    else:
        ev_file = p.parent / f"eval_{ctx.placement}.json" if ctx.placement else None
    eval_counts: dict[str, int] | None = None
    match: bool | None = None
    if ev_file is None or not ev_file.is_file():
        return None, eval_counts, match
    counts = tally.counts
    try:
        tc = json.loads(ev_file.read_text()).get("trace_counts", {})
    except json.JSONDecodeError as err:
        tally.bad(0, f"{ev_file.name} is not JSON ({err})")
        tc = None
    if tc is not None:
        eval_counts = {k: int(tc.get(k, 0)) for k in EVENT_KINDS}
        match = eval_counts == counts
        if not match:
            diff = {k: (counts[k], eval_counts[k]) for k in EVENT_KINDS if counts[k] != eval_counts[k]}
            tally.bad(0, f"event counts differ from {ev_file.name}'s trace_counts (trace, eval): {diff}")
        if ctx.guard is not None and int(tc.get("slot_fire_ungrounded", 0)):
            tally.bad(0, f"{ev_file.name} counts {tc['slot_fire_ungrounded']} ungrounded slot firing steps under "
                         f"{ctx.guard.upper()}")
    return ev_file, eval_counts, match


def _holds_beside(trace: Path, given: Mapping[str, str] | None) -> dict[str, str]:
    cfg = trace.parent / "config.json"
    found: dict[str, str] = {}
    if cfg.is_file():
        try:
            found = slot_holds(json.loads(cfg.read_text()).get("env_id"))
        except json.JSONDecodeError:
            found = {}
    return {**found, **(given or {})}


def audit_path(paths: str | Path | Sequence[str | Path], *, holds: Mapping[str, str] | None = None) -> AuditReport:
    """Audit trace files, run directories, or folders searched for ``trace_*.jsonl[.gz]`` (recursively).

    Each trace's compound hold rules come from ``holds`` or from its run's ``config.json`` (see
    :func:`slot_holds`); each is compared with the ``eval_<placement>.json`` beside it. Eval files
    under a folder without a trace beside them are listed (not audited).

    Raises:
        AuditError: a path that does not exist, or a folder without any trace.
    """
    items = [paths] if isinstance(paths, str | Path) else list(paths)
    traces: list[Path] = []
    orphans: list[str] = []
    for item in items:
        p = Path(item)
        if p.is_file():
            traces.append(p)
        elif p.is_dir():
            found = sorted(q for q in p.rglob("trace_*.jsonl*") if _placement_of(q) is not None)
            if not found:
                raise AuditError(f"no trace_*.jsonl[.gz] under {str(p)!r}; run `precondrl eval RUN_DIR` to write one")
            traces += found
            for ev in sorted(p.rglob("eval_*.json")):
                pl = ev.stem[len("eval_"):]
                if not any((ev.parent / f"trace_{pl}.jsonl{s}").exists() for s in ("", ".gz")):
                    try:
                        named = json.loads(ev.read_text()).get("trace")
                    except json.JSONDecodeError:
                        named = None
                    if named:  # it had a trace, which is not here
                        orphans.append(str(ev))
        else:
            raise AuditError(f"{str(p)!r} does not exist; pass a run directory or a trace_<placement>.jsonl[.gz]")
    seen: set[Path] = set()
    out = []
    for t in traces:
        if t.resolve() in seen:
            continue
        seen.add(t.resolve())
        out.append(audit_trace(t, holds=_holds_beside(t, holds)))
    return AuditReport(tuple(out), tuple(orphans))
