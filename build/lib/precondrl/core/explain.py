"""Why an action is legal or not: :class:`Explanation`, built by :meth:`PreconditionBN.explain`.

The explanation names each rule of the env action, whether it holds, and the value of every
predicate and subgoal it reads (its literals), plus the ``fire_when`` conditions that decide
whether the verifier fires the action on its own.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from precondrl.core.nodes import Evaluation, SubgoalTracker

if TYPE_CHECKING:
    from precondrl.core.bn import PreconditionBN

__all__ = ["Explanation", "explain"]


@dataclass(frozen=True)
class Explanation:
    """Why an action is legal or not, in terms of its rule's parents."""

    action: int
    kind: Literal["navigation", "structural", "inert"]
    legal: bool
    rules: tuple[tuple[str, str, bool, tuple[tuple[str, bool], ...]], ...]
    active_subgoal: str | None
    fire_when: tuple[tuple[str, str, bool], ...] = ()  # (action, condition, holds) for actions that have one

    def __str__(self) -> str:
        """The explanation as lines of text (the rules, their literals and any ``fire_when``)."""
        if self.kind == "navigation":
            return f"action {self.action} is navigation: always legal, never gated"
        if self.kind == "inert":
            return f"action {self.action} is neither navigation nor structural: masked out"
        lines = [f"action {self.action} is {'LEGAL' if self.legal else 'ILLEGAL'} (g* = {self.active_subgoal})"]
        for name, text, ok, lits in self.rules:
            held = ", ".join(f"{n}={'T' if v else 'F'}" for n, v in lits)
            lines.append(f"  {name}: {text!r} is {'true' if ok else 'false'} because {held}")
        for name, text, ok in self.fire_when:
            lines.append(f"  {name} fires on its own only when {text!r}, which is {'true' if ok else 'false'}")
        return "\n".join(lines)


def explain(bn: PreconditionBN, action: int, obs: Any | Evaluation, *, env: Any = None,
            tracker: SubgoalTracker | None = None) -> Explanation:
    """What :meth:`PreconditionBN.explain` returns (see there): ``action``'s rules on ``obs``."""
    bn.check_action(action)
    if isinstance(obs, Evaluation):
        ev = obs
    else:
        ev = bn.evaluate(obs, env=env, tracker=copy.deepcopy(tracker) if tracker is not None else None)
    kind = bn.kind_of(action)
    values = ev.values()
    rules = tuple(
        (sa.name, str(r), bool(ev.legal[i]), tuple(r.literals(values)))
        for i, (sa, r) in enumerate(zip(bn.structural, bn.rules, strict=True))
        if sa.action == action
    )
    legal = kind == "navigation" or any(ok for _, _, ok, _ in rules)
    fire = tuple((sa.name, str(f), f.evaluate(values))
                 for sa, f in zip(bn.structural, bn.fire_rules, strict=True) if f is not None and sa.action == action)
    return Explanation(int(action), kind, legal, rules, ev.active_subgoal_name, fire)
