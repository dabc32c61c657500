"""Typed exceptions. Every message names the bad value and says how to fix it."""

from __future__ import annotations


class PrecondError(Exception):
    """Base class of every error raised by precondrl."""


class BNValidationError(PrecondError, ValueError):
    """A precondition BN is malformed (raised at construction, never later)."""


class RuleSyntaxError(BNValidationError):
    """A rule expression could not be parsed."""


class UnknownNameError(BNValidationError):
    """A rule or a node refers to a name the BN does not declare."""


class CycleError(BNValidationError):
    """The BN's parent relation has a cycle."""


class ActionSpaceMismatchError(PrecondError, ValueError):
    """A wrapper was put on an env whose action space does not match the BN."""


class InvalidActionError(PrecondError, ValueError):
    """An action outside the action space was passed to a placement."""


class EmptyMaskError(PrecondError, RuntimeError):
    """An action mask allowed no action at all."""


class UnknownEnvError(PrecondError, KeyError):
    """An ENV id is not registered with precondrl."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class CheckpointError(PrecondError, RuntimeError):
    """A checkpoint is missing or cannot be read."""


class ObservationLayoutError(PrecondError, ValueError):
    """An observation does not have the layout a domain's BN expects."""


def check_discrete_action(action: object, n: int, what: str = "action", hint: str = "") -> int:
    """Return ``action`` as an int in ``[0, n)`` or raise :class:`InvalidActionError` naming it.

    Accepts Python and numpy integers (and 0-d arrays); rejects floats that are not whole numbers.
    """
    try:
        a = int(action)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise InvalidActionError(f"{what} {action!r} is not an integer action id{hint}") from None
    if isinstance(action, str) or a != action:  # int("1") and int(2.5) succeed, but neither is an id
        raise InvalidActionError(f"{what} {action!r} is not an integer action id (valid ids are 0..{n - 1}){hint}")
    if not 0 <= a < n:
        raise InvalidActionError(f"{what} {action!r} is out of range: valid ids are 0..{n - 1}{hint}")
    return a
