"""The legality gate shared by SV and SE: block illegal structural actions, auto-fire legal ones."""

from __future__ import annotations

from typing import Literal, NamedTuple

from precondrl.core.bn import Evaluation, PreconditionBN

__all__ = ["CHOOSE_FALLBACK", "Decision", "Gate"]

CHOOSE_FALLBACK = -1
"""``Decision.executed`` of a block on a BN without ``noop_action``: the wrapper picks the action (``Verifier``'s ``fallback``)."""


class Decision(NamedTuple):
    """What the gate did with one proposed action.

    ``kind`` is None when nothing structural happened (a navigation action passed through);
    ``blocked`` names the policy's illegal structural proposal (also set when the gate then
    auto-fired a legal one instead, ``kind == "autofired"``).
    """

    executed: int
    kind: str | None
    structural: tuple[str, ...]
    legal: bool | None
    blocked: tuple[str, ...] = ()


class Gate:
    """Decide the executed action from a proposal and the BN's evaluation.

    Rules (paper section 3.2):
      * a proposed structural action whose rule is false is blocked (replaced by the BN's
        ``noop_action``, or by the auto-fired action below; on a BN without a no-op the decision's
        ``executed`` is :data:`CHOOSE_FALLBACK` and the wrapper picks a non-structural action);
      * when no legal structural action is proposed, the legal structural actions consistent
        with g* (``serves`` unset or equal to g*) are candidates; a unique candidate fires;
      * ``fire_when=True`` (SV) also requires each action's ``fire_when`` condition: the verifier's
        initiative for a policy that can fire structural actions itself. SE and SL's labels
        leave it off: their policy cannot fire them, so the BN must wherever they are legal;
      * several candidates: ``on_ambiguous="skip"`` fires none (SV, as in the paper),
        ``"first"`` fires the first in declaration order (SE, whose policy cannot choose);
      * ``autofire=False`` never fires on its own: blocking only (classic shielding);
        ``autofire="on_block"`` fires the unique candidate only in place of a blocked structural
        proposal (it corrects the policy's structural choice, never overrides its navigation).

    Decisions depend only on (predicate/subgoal state, proposal); the wrappers memoise them per
    BN state (see ``Observer.memoize_decisions``).
    """

    def __init__(self, bn: PreconditionBN, *, on_ambiguous: Literal["skip", "first"] = "skip",
                 autofire: bool | Literal["on_block"] = True, fire_when: bool = False) -> None:
        if on_ambiguous not in ("skip", "first"):
            raise ValueError(f"on_ambiguous must be 'skip' or 'first', got {on_ambiguous!r}")
        if autofire not in (True, False, "on_block"):
            raise ValueError(f"autofire must be True, False or 'on_block', got {autofire!r}")
        self.bn = bn
        self.on_ambiguous = on_ambiguous
        self.autofire = autofire
        self.fire_when = fire_when

    def candidates(self, ev: Evaluation) -> tuple[int, ...]:
        """Indices of legal structural actions consistent with g* (and whose ``fire_when`` holds, if read)."""
        g, serves = ev.active_subgoal, self.bn.serves
        ok = ev.fireable if self.fire_when else ev.legal
        return tuple(i for i, o in enumerate(ok) if o and (serves[i] is None or serves[i] == g))

    def decide(self, proposed: int, ev: Evaluation) -> Decision:
        """The executed action and what happened, for the proposal ``proposed`` in the state ``ev`` (rules above)."""
        bn = self.bn
        names = [sa.name for sa in bn.structural]
        blocked: tuple[str, ...] = ()
        if proposed in bn.structural_ids:
            same = [i for i, sa in enumerate(bn.structural) if sa.action == proposed]
            legal_same = [i for i in same if ev.legal[i]]
            if legal_same:
                return Decision(proposed, "fired", (names[legal_same[0]],), True)
            blocked = tuple(names[i] for i in same)
        fire = self.autofire is True or (self.autofire == "on_block" and bool(blocked))
        cand = self.candidates(ev) if fire else ()
        if len(cand) == 1 or (cand and self.on_ambiguous == "first"):
            return Decision(bn.structural[cand[0]].action, "autofired", (names[cand[0]],), True, blocked)
        if blocked:
            noop = bn.noop_action
            return Decision(CHOOSE_FALLBACK if noop is None else noop, "blocked", blocked, None, blocked)
        if cand:
            return Decision(proposed, "ambiguous", tuple(names[i] for i in cand), None)
        return Decision(proposed, None, (), None)
