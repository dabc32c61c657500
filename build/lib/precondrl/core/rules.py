"""Boolean rule expressions over predicate and subgoal names.

A rule such as ``"fingers_open & ~holding & reached"`` is tokenised and parsed into a small
AST (never ``eval``-ed), so it can be validated against the BN, printed, traced and
evaluated either on one assignment or on a whole batch of them with one numpy operation per
node.

Grammar (lowest precedence first)::

    expr := term (("|" | "or") term)*
    term := factor (("&" | "and") factor)*
    factor := ("~" | "!" | "not") factor | "(" expr ")" | "true" | "false" | NAME

Example:
    >>> r = parse_rule("a & ~(b | c)")
    >>> r.evaluate({"a": True, "b": False, "c": False})
    True
    >>> str(r)
    'a & ~(b | c)'
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from precondrl.core.errors import RuleSyntaxError

__all__ = ["MAX_DEPTH", "RESERVED_NAMES", "And", "Const", "Not", "Or", "Rule", "Var", "parse_rule"]

Bits = Sequence[bool]


class Rule:
    """Base class of rule AST nodes."""

    def names(self) -> frozenset[str]:
        """Every name the rule reads."""
        raise NotImplementedError

    def evaluate(self, values: Mapping[str, bool]) -> bool:
        """Evaluate on one assignment of names to booleans."""
        raise NotImplementedError

    def compile(self, index: Mapping[str, int]) -> Callable[[Bits], bool]:
        """Return a closure that evaluates the rule on a bit vector laid out by ``index``."""
        raise NotImplementedError

    def evaluate_batch(self, bits: np.ndarray, index: Mapping[str, int]) -> np.ndarray:
        """Evaluate on ``bits`` of shape ``(N, D)``; one numpy op per AST node, no loop over N."""
        raise NotImplementedError

    def literals(self, values: Mapping[str, bool]) -> list[tuple[str, bool]]:
        """The names this rule reads with their current values, in reading order."""
        seen: dict[str, bool] = {}
        self._collect(values, seen)
        return list(seen.items())

    def _collect(self, values: Mapping[str, bool], seen: dict[str, bool]) -> None:
        raise NotImplementedError

    def _prec(self) -> int:
        return 3


@dataclass(frozen=True)
class Const(Rule):
    """``true`` or ``false``."""

    value: bool

    def names(self) -> frozenset[str]:
        """No names: a constant reads nothing."""
        return frozenset()

    def evaluate(self, values: Mapping[str, bool]) -> bool:
        """The constant, whatever ``values`` holds."""
        return self.value

    def compile(self, index: Mapping[str, int]) -> Callable[[Bits], bool]:
        """A closure returning the constant."""
        v = self.value
        return lambda bits: v

    def evaluate_batch(self, bits: np.ndarray, index: Mapping[str, int]) -> np.ndarray:
        """The constant for each of the N rows."""
        return np.full(bits.shape[0], self.value, dtype=bool)

    def _collect(self, values: Mapping[str, bool], seen: dict[str, bool]) -> None:
        return None

    def __str__(self) -> str:
        return "true" if self.value else "false"


@dataclass(frozen=True)
class Var(Rule):
    """A predicate or subgoal, by name."""

    name: str

    def names(self) -> frozenset[str]:
        """The one name it reads."""
        return frozenset((self.name,))

    def evaluate(self, values: Mapping[str, bool]) -> bool:
        """The value of its name."""
        return bool(values[self.name])

    def compile(self, index: Mapping[str, int]) -> Callable[[Bits], bool]:
        """A closure reading its bit."""
        i = index[self.name]
        return lambda bits: bool(bits[i])

    def evaluate_batch(self, bits: np.ndarray, index: Mapping[str, int]) -> np.ndarray:
        """Its column of ``bits``."""
        return bits[:, index[self.name]].astype(bool, copy=False)

    def _collect(self, values: Mapping[str, bool], seen: dict[str, bool]) -> None:
        seen.setdefault(self.name, bool(values[self.name]))

    def __str__(self) -> str:
        return self.name


@dataclass(frozen=True)
class Not(Rule):
    """``~child``."""

    child: Rule

    def names(self) -> frozenset[str]:
        """The names the child reads."""
        return self.child.names()

    def evaluate(self, values: Mapping[str, bool]) -> bool:
        """The child's value, negated."""
        return not self.child.evaluate(values)

    def compile(self, index: Mapping[str, int]) -> Callable[[Bits], bool]:
        """A closure negating the child's closure."""
        f = self.child.compile(index)
        return lambda bits: not f(bits)

    def evaluate_batch(self, bits: np.ndarray, index: Mapping[str, int]) -> np.ndarray:
        """The child's column, negated."""
        return ~self.child.evaluate_batch(bits, index)

    def _collect(self, values: Mapping[str, bool], seen: dict[str, bool]) -> None:
        self.child._collect(values, seen)

    def __str__(self) -> str:
        inner = str(self.child)
        return f"~{inner}" if self.child._prec() >= 3 else f"~({inner})"


@dataclass(frozen=True)
class _NAry(Rule):
    children: tuple[Rule, ...]
    _symbol = ""

    def names(self) -> frozenset[str]:
        out: frozenset[str] = frozenset()
        for c in self.children:
            out = out | c.names()
        return out

    def _collect(self, values: Mapping[str, bool], seen: dict[str, bool]) -> None:
        for c in self.children:
            c._collect(values, seen)

    def __str__(self) -> str:
        parts = []
        for c in self.children:
            s = str(c)
            parts.append(s if c._prec() > self._prec() else f"({s})")
        return f" {self._symbol} ".join(parts)


@dataclass(frozen=True)
class And(_NAry):
    """``c1 & c2 & ...``."""

    _symbol = "&"

    def evaluate(self, values: Mapping[str, bool]) -> bool:
        """True iff every child holds (stops at the first that does not)."""
        return all(c.evaluate(values) for c in self.children)

    def compile(self, index: Mapping[str, int]) -> Callable[[Bits], bool]:
        """A closure that is true iff every child's closure is."""
        fs = tuple(c.compile(index) for c in self.children)
        return lambda bits: all(f(bits) for f in fs)

    def evaluate_batch(self, bits: np.ndarray, index: Mapping[str, int]) -> np.ndarray:
        """The children's columns, and-ed."""
        out = self.children[0].evaluate_batch(bits, index).copy()
        for c in self.children[1:]:
            out &= c.evaluate_batch(bits, index)
        return out

    def _prec(self) -> int:
        return 2


@dataclass(frozen=True)
class Or(_NAry):
    """``c1 | c2 | ...``."""

    _symbol = "|"

    def evaluate(self, values: Mapping[str, bool]) -> bool:
        """True iff some child holds (stops at the first that does)."""
        return any(c.evaluate(values) for c in self.children)

    def compile(self, index: Mapping[str, int]) -> Callable[[Bits], bool]:
        """A closure that is true iff some child's closure is."""
        fs = tuple(c.compile(index) for c in self.children)
        return lambda bits: any(f(bits) for f in fs)

    def evaluate_batch(self, bits: np.ndarray, index: Mapping[str, int]) -> np.ndarray:
        """The children's columns, or-ed."""
        out = self.children[0].evaluate_batch(bits, index).copy()
        for c in self.children[1:]:
            out |= c.evaluate_batch(bits, index)
        return out

    def _prec(self) -> int:
        return 1


MAX_DEPTH = 64
"""Deepest nesting of ``~`` and parentheses a rule may have (evaluation recurses once per level)."""

_TOKEN = re.compile(r"\s*(?:(?P<op>[()&|~!])|(?P<name>[A-Za-z_][A-Za-z0-9_.]*)|(?P<bad>\S))")
_WORD_OPS = {"and": "&", "or": "|", "not": "~"}
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.]*")
RESERVED_NAMES = frozenset(("and", "or", "not", "true", "false"))  # any case: the tokeniser reads them as keywords


def _quote(text: str) -> str:
    """The rule's text for a message: quoted, cut in the middle when it is long."""
    return repr(text) if len(text) <= 200 else f"{text[:80]!r}...{text[-40:]!r} ({len(text)} characters)"


def _tokenise(text: str) -> list[tuple[str, int]]:
    tokens: list[tuple[str, int]] = []
    for m in _TOKEN.finditer(text):  # contiguous: every character but trailing whitespace starts a match
        kind = m.lastgroup or "bad"  # one named group always matched
        if kind == "bad":
            raise RuleSyntaxError(
                f"rule {_quote(text)}: unexpected character {m.group('bad')!r} at column {m.start('bad')}; "
                "use names, '&', '|', '~' and parentheses"
            )
        tok = m.group(kind)
        tokens.append((_WORD_OPS.get(tok.lower(), tok) if kind == "name" else tok, m.start(kind)))
    return tokens


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokenise(text)
        self.i = 0
        self.depth = 0

    def _peek(self) -> str | None:
        return self.tokens[self.i][0] if self.i < len(self.tokens) else None

    def _fail(self, what: str) -> RuleSyntaxError:
        where = self.tokens[self.i][1] if self.i < len(self.tokens) else len(self.text)
        return RuleSyntaxError(f"rule {_quote(self.text)}: {what} at column {where}")

    def parse(self) -> Rule:
        if not self.tokens:
            raise RuleSyntaxError(f"rule {self.text!r} is empty (nothing to parse at column 0); "
                                  "write e.g. 'a & ~b' (or 'true')")
        node = self._expr()
        if self.i != len(self.tokens):
            raise self._fail(f"unexpected {self._peek()!r}")
        return node

    def _expr(self) -> Rule:
        parts = [self._term()]
        while self._peek() == "|":
            self.i += 1
            parts.append(self._term())
        return parts[0] if len(parts) == 1 else Or(tuple(parts))

    def _term(self) -> Rule:
        parts = [self._factor()]
        while self._peek() == "&":
            self.i += 1
            parts.append(self._factor())
        return parts[0] if len(parts) == 1 else And(tuple(parts))

    def _factor(self) -> Rule:
        tok = self._peek()
        if tok is None:
            raise self._fail("expression ends early")
        if tok in ("~", "!", "("):
            if self.depth >= MAX_DEPTH:  # recursion below is bounded; so is every later walk of the tree
                raise self._fail(f"nesting deeper than {MAX_DEPTH} levels of '~' and '('; simplify the rule")
            self.depth += 1
            self.i += 1
            if tok == "(":
                node = self._expr()
                if self._peek() != ")":
                    raise self._fail("missing ')'")
                self.i += 1
            else:
                node = Not(self._factor())
            self.depth -= 1
            return node
        if tok in (")", "&", "|"):
            raise self._fail(f"expected a name, '~' or '(' but found {tok!r}")
        self.i += 1
        if tok.lower() in ("true", "false"):
            return Const(tok.lower() == "true")
        return Var(tok)


def parse_rule(text: str | Rule) -> Rule:
    """Parse a rule expression; a :class:`Rule` is returned unchanged.

    Raises:
        RuleSyntaxError: the text is not a well-formed expression (the message gives the column).
    """
    if isinstance(text, Rule):
        _check_tree(text)
        return text
    if not isinstance(text, str):
        raise RuleSyntaxError(
            f"a rule must be a string such as 'a & ~b' (or a Rule), got {type(text).__name__} {_short(text)}")
    return _Parser(text).parse()


def _short(value: object) -> str:
    try:
        text = repr(value)
    except Exception:
        return f"<{type(value).__name__} object>"
    return text if len(text) <= 80 else text[:77] + "..."


def _check_tree(rule: Rule) -> None:
    """Validate a hand-built rule tree (no recursion): known node types, well-typed fields, bounded depth.

    The depth counted is that of the tree's printed form (its ``~`` and parentheses), so a tree passes
    exactly when ``parse_rule(str(tree))`` does.

    Raises:
        RuleSyntaxError: naming the bad node.
    """
    stack: list[tuple[Rule, int]] = [(rule, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise RuleSyntaxError(f"rule tree nests deeper than {MAX_DEPTH} levels of '~' and '(' when printed; "
                                  "simplify it")
        if isinstance(node, Const):
            if not isinstance(node.value, bool | np.bool_):
                raise RuleSyntaxError(f"Const({_short(node.value)}): the value must be True or False")
        elif isinstance(node, Var):
            if not isinstance(node.name, str) or _NAME.fullmatch(node.name) is None or node.name.lower() in RESERVED_NAMES:
                raise RuleSyntaxError(f"Var({_short(node.name)}): the name must be a predicate or subgoal name")
        elif isinstance(node, Not):
            if not isinstance(node.child, Rule):
                raise RuleSyntaxError(f"Not({_short(node.child)}): the child must be a Rule")
            stack.append((node.child, depth + 1 + (node.child._prec() < 3)))  # ~x or ~(x | y)
        elif isinstance(node, And | Or):
            kids = node.children
            if not isinstance(kids, tuple) or not kids or not all(isinstance(c, Rule) for c in kids):
                raise RuleSyntaxError(
                    f"{type(node).__name__}({_short(kids)}): children must be a non-empty tuple of Rules")
            stack.extend((c, depth + (c._prec() <= node._prec())) for c in kids)  # parenthesised when printed
        else:
            raise RuleSyntaxError(
                f"{type(node).__name__} is not a rule node precondrl can evaluate; build rules from "
                "Const, Var, Not, And and Or, or pass the rule as a string")
