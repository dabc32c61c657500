"""Traceability: every structural firing, block and override, traced to its rule and predicates."""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Literal, Protocol

__all__ = ["EVENT_KINDS", "EpisodeCounts", "JsonlTracer", "MemoryTracer", "TraceEvent", "Tracer", "add_counts", "episode_counts"]

EventKind = Literal["fired", "autofired", "blocked", "ambiguous", "illegal"]
#: ``fired``: the policy's own structural action ran (legal, or under SL, legal by the BN);
#: ``autofired``: the gate fired a legal structural action the policy did not propose;
#: ``blocked``: the policy's structural action was illegal and did not run;
#: ``ambiguous``: several structural actions were legal, the gate did not pick one (SV);
#: ``illegal``: an illegal structural action ran (SL only: SV and SE never let one through).
EVENT_KINDS: tuple[str, ...] = ("fired", "autofired", "blocked", "ambiguous", "illegal")


@dataclass(frozen=True)
class TraceEvent:
    """One intervention or structural firing.

    Attributes:
        step: step index within the episode (0-based, the step this action was taken at).
        episode: episode index of this wrapper (several wrappers may share one tracer: use
            ``reset_seed`` to tell their episodes apart). Bookkeeping, not content: equality
            ignores it, so the same decision after the same seeded reset compares equal (as
            Gymnasium's ``check_env`` expects of a step's ``info``).
        placement: ``"sv"``, ``"se"`` or ``"sl"``.
        kind: one of :data:`EVENT_KINDS`.
        policy_action: what the policy proposed (env action id).
        executed_action: what the env ran.
        structural: names of the structural actions concerned.
        legal: whether the executed structural action's rule held (None if none executed).
        rules: ``{name: rule text}`` of the structural actions concerned.
        values: predicate and subgoal values the decision was made on.
        active_subgoal: g* at decision time.
        blocked: the policy's illegal structural proposal, when the gate blocked it.
        reset_seed: the seed of the episode's ``reset`` (None if it was unseeded).
        env_index: the sub-env inside a vector env (set by :class:`~precondrl.placements.vector.MaskedVectorEnv`;
            None for a single env).
    """

    step: int
    episode: int = field(compare=False)
    placement: str
    kind: str
    policy_action: Any
    executed_action: Any
    structural: tuple[str, ...]
    legal: bool | None
    rules: dict[str, str]
    values: dict[str, bool]
    active_subgoal: str | None
    blocked: tuple[str, ...] = ()
    reset_seed: int | None = None
    env_index: int | None = None

    @classmethod
    def _from_fields(cls, fields: dict[str, Any]) -> TraceEvent:
        """Build from every field, without the frozen ``__init__``'s per-field ``object.__setattr__``.

        The wrappers' step calls this on every structural firing; ``fields`` must name every field.
        """
        event = object.__new__(cls)
        event.__dict__.update(fields)
        return event

    def to_dict(self) -> dict[str, Any]:
        """The event as a JSON-able dict (tuples as lists), one line of a JSON Lines trace."""
        d = asdict(self)
        d["structural"] = list(self.structural)
        d["blocked"] = list(self.blocked)
        return d


class Tracer(Protocol):
    """Anything that receives trace events."""

    def record(self, event: TraceEvent) -> None:
        """Receive one event (called by the placement wrappers as it happens)."""
        ...


class MemoryTracer:
    """Keeps events in a list (tests, notebooks)."""

    def __init__(self) -> None:
        self.events: list[TraceEvent] = []

    def record(self, event: TraceEvent) -> None:
        """Append ``event`` to :attr:`events`."""
        self.events.append(event)

    def counts(self) -> Counter[str]:
        """How many events of each kind were recorded."""
        return Counter(e.kind for e in self.events)


class JsonlTracer:
    """Writes one JSON object per event to a JSON Lines file.

    Example:
        >>> import tempfile, os
        >>> path = os.path.join(tempfile.mkdtemp(), "trace.jsonl")
        >>> with JsonlTracer(path) as t:
        ...     pass
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh: IO[str] | None = self.path.open("a", encoding="utf-8")

    def record(self, event: TraceEvent) -> None:
        """Write ``event`` as one JSON line.

        Raises:
            ValueError: the tracer is closed.
        """
        if self._fh is None:
            raise ValueError(f"JsonlTracer({str(self.path)!r}) is closed")
        self._fh.write(json.dumps(event.to_dict()) + "\n")

    def __deepcopy__(self, memo: dict[int, Any]) -> JsonlTracer:
        return self  # a sink is shared, never copied (gymnasium's RecordConstructorArgs deep-copies kwargs)

    def close(self) -> None:
        """Close the file (idempotent); later :meth:`record` calls raise."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> JsonlTracer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def EpisodeCounts() -> dict[str, int]:
    """A fresh per-episode counter of every event kind (all zero)."""
    return dict.fromkeys(EVENT_KINDS, 0)


def episode_counts(info: Mapping[str, Any]) -> dict[str, int]:
    """The event counts a placement wrapper put in an episode's last ``info`` (``info["precond"]["episode"]``; {} if none)."""
    return {kind: int(n) for kind, n in info.get("precond", {}).get("episode", {}).items()}


def add_counts(total: dict[str, int], counts: Mapping[str, int]) -> None:
    """Add ``counts`` into ``total`` in place (kinds missing from ``total`` start at 0)."""
    for kind, n in counts.items():
        total[kind] = total.get(kind, 0) + int(n)
