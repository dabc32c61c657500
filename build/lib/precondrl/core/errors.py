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


class ObservationError(PrecondError, ValueError):
    """An observation the BN cannot evaluate: a state read a NaN or an infinity, or the layout is wrong."""


class ObservationLayoutError(ObservationError):
    """An observation does not have the layout a domain's BN expects (shape, dtype, keys)."""


def describe(value: object, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters, then an array's shape and dtype; never raises."""
    try:
        text = repr(value)
    except Exception:  # a broken __repr__ must not hide the real error
        text = f"<{type(value).__name__} object>"
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    try:
        shape, dtype = getattr(value, "shape", None), getattr(value, "dtype", None)
        if isinstance(shape, tuple) and shape and dtype is not None:
            text += f" (shape {shape}, dtype {dtype})"
    except Exception:
        pass
    return text


def check_discrete_action(action: object, n: int, what: str = "action", hint: str = "") -> int:
    """Return ``action`` as an int in ``[0, n)`` or raise :class:`InvalidActionError` naming it.

    Accepts Python and numpy integers, 0-d integer arrays, bools (Python's and numpy's, as
    gymnasium's ``Discrete`` does) and floats that are whole numbers. Rejects NaN, infinities,
    other floats, strings, ``None``, arrays with a dimension and any other object.
    """
    if type(action) is int:  # the common case, checked first
        if 0 <= action < n:
            return action
        raise InvalidActionError(f"{what} {action!r} is out of range: valid ids are 0..{n - 1}{hint}")
    ids = f"an integer action id in 0..{n - 1}"
    try:
        scalar = not isinstance(action, str | bytes | bytearray) and getattr(action, "ndim", 0) == 0
        a = int(action) if scalar else 0  # type: ignore[call-overload]
        whole = scalar and bool(a == action)  # int("1") and int(2.5) succeed, but neither is an id
    except Exception:  # NaN (ValueError), inf (OverflowError), None and objects (TypeError), a broken __int__
        whole = False
    if not whole:
        raise InvalidActionError(f"{what} {describe(action)} is not {ids}{hint}")
    if not 0 <= a < n:
        raise InvalidActionError(f"{what} {describe(action)} is out of range: valid ids are 0..{n - 1}{hint}")
    return a
