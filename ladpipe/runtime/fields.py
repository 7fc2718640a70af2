"""Field expressions: how a protocol maps a message's fields to a role's columns, parsed safely (never ``eval``).

The language: field paths with indices (``twist.angular.z``, ``axes[1]``, ``vector.x``), numbers, ``+ - * /``,
unary ``-``, comparisons (``< <= > >= == !=``), parentheses and the functions ``atan2, hypot, abs, isfinite,
min, max``. :func:`parse` turns a text into a small tree (:class:`Expr`); :meth:`Expr.evaluate` runs it on a
decoded message (attributes or mapping keys, list indices) on the chair; ``ladpipe.sync.fields`` compiles the
same tree to column expressions over ingested Parquet. One grammar, two evaluators over the same tree.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

__all__ = [
    "CANDIDATE_SEPARATOR",
    "FUNCTIONS",
    "Call",
    "ColumnReader",
    "Compare",
    "Expr",
    "ExpressionError",
    "Field",
    "Neg",
    "Num",
    "Op",
    "join_candidates",
    "parse",
    "split_candidates",
]


class ExpressionError(ValueError):
    """A field expression that does not parse (the message says where and why)."""


#: Functions an expression may call, with their arity.
FUNCTIONS: dict[str, tuple[int, Callable[..., float]]] = {
    "atan2": (2, math.atan2),
    "hypot": (2, math.hypot),
    "abs": (1, abs),
    "isfinite": (1, lambda x: float(math.isfinite(x))),
    "min": (2, min),
    "max": (2, max),
}

#: The longest expression text, the most tokens and the deepest nesting (parentheses, signs, calls) it may have:
#: the parser and both evaluators recurse over the tree, and a protocol's expression is a line, not a program.
MAX_CHARS = 1000
MAX_TOKENS = 200
MAX_NESTING = 32

_TOKEN = re.compile(
    r"\s*(?:(?P<num>\d+\.\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|\d+(?:[eE][-+]?\d+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z_0-9]*)|(?P<op><=|>=|==|!=|[-+*/()<>\[\].,]))"
)


@dataclass(frozen=True)
class Expr:
    """A parsed expression."""

    def evaluate(self, message: Any) -> float:
        raise NotImplementedError

    def fields(self) -> tuple[Field, ...]:
        """Every field path the expression reads."""
        return ()


@dataclass(frozen=True)
class Num(Expr):
    value: float

    def evaluate(self, message: Any) -> float:
        return self.value


@dataclass(frozen=True)
class Field(Expr):
    """A field path: names and list indices, e.g. ``("vector", "x")`` or ``("axes", 1)``."""

    path: tuple[str | int, ...]

    def evaluate(self, message: Any) -> float:
        value = message
        for part in self.path:
            value = value[part] if isinstance(part, int) or isinstance(value, Mapping) else getattr(value, part)
        return float(value)

    def fields(self) -> tuple[Field, ...]:
        return (self,)

    def __str__(self) -> str:
        out = ""
        for part in self.path:
            out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
        return out


@dataclass(frozen=True)
class Neg(Expr):
    arg: Expr

    def evaluate(self, message: Any) -> float:
        return -self.arg.evaluate(message)

    def fields(self) -> tuple[Field, ...]:
        return self.arg.fields()


_ARITH: dict[str, Callable[[float, float], float]] = {
    "+": lambda a, b: a + b,
    "-": lambda a, b: a - b,
    "*": lambda a, b: a * b,
    "/": lambda a, b: a / b if b != 0 else (math.copysign(math.inf, a) if a else math.nan),
}
_COMPARE: dict[str, Callable[[float, float], bool]] = {
    "<": lambda a, b: a < b,
    "<=": lambda a, b: a <= b,
    ">": lambda a, b: a > b,
    ">=": lambda a, b: a >= b,
    "==": lambda a, b: a == b,
    "!=": lambda a, b: a != b,
}


@dataclass(frozen=True)
class Op(Expr):
    op: str
    left: Expr
    right: Expr

    def evaluate(self, message: Any) -> float:
        return _ARITH[self.op](self.left.evaluate(message), self.right.evaluate(message))

    def fields(self) -> tuple[Field, ...]:
        return (*self.left.fields(), *self.right.fields())


@dataclass(frozen=True)
class Compare(Expr):
    op: str
    left: Expr
    right: Expr

    def evaluate(self, message: Any) -> float:
        return float(_COMPARE[self.op](self.left.evaluate(message), self.right.evaluate(message)))

    def fields(self) -> tuple[Field, ...]:
        return (*self.left.fields(), *self.right.fields())


@dataclass(frozen=True)
class Call(Expr):
    name: str
    args: tuple[Expr, ...]

    def evaluate(self, message: Any) -> float:
        return float(FUNCTIONS[self.name][1](*(a.evaluate(message) for a in self.args)))

    def fields(self) -> tuple[Field, ...]:
        return tuple(f for a in self.args for f in a.fields())


class _Parser:
    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens: list[tuple[str, str, int]] = []
        self.depth = 0
        pos = 0
        while pos < len(text):
            if len(self.tokens) >= MAX_TOKENS:
                raise ExpressionError(f"more than {MAX_TOKENS} tokens in {_shown(text)}: split it into shorter ones")
            if text[pos:].strip() == "":
                break
            m = _TOKEN.match(text, pos)
            if m is None or m.end() == pos:
                raise ExpressionError(f"unexpected character {text[pos:].lstrip()[:1]!r} at {pos} in {text!r}")
            kind = m.lastgroup or ""
            self.tokens.append((kind, m.group(kind), m.start(kind)))
            pos = m.end()
        self.i = 0

    def peek(self) -> tuple[str, str, int] | None:
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def take(self, value: str | None = None) -> tuple[str, str, int]:
        tok = self.peek()
        if tok is None:
            raise ExpressionError(f"{self.text!r} ends early" + (f" (expected {value!r})" if value else ""))
        if value is not None and tok[1] != value:
            raise ExpressionError(f"expected {value!r} at {tok[2]} in {self.text!r}, found {tok[1]!r}")
        self.i += 1
        return tok

    def expression(self) -> Expr:
        left = self.sum()
        tok = self.peek()
        if tok is not None and tok[1] in _COMPARE:
            self.take()
            return Compare(tok[1], left, self.sum())
        return left

    def sum(self) -> Expr:
        out = self.product()
        while (tok := self.peek()) is not None and tok[1] in ("+", "-"):
            self.take()
            out = Op(tok[1], out, self.product())
        return out

    def product(self) -> Expr:
        out = self.unary()
        while (tok := self.peek()) is not None and tok[1] in ("*", "/"):
            self.take()
            out = Op(tok[1], out, self.unary())
        return out

    def unary(self) -> Expr:
        self.depth += 1
        try:
            if self.depth > MAX_NESTING:
                raise ExpressionError(f"nested deeper than {MAX_NESTING} levels in {_shown(self.text)}")
            tok = self.peek()
            if tok is not None and tok[1] in ("-", "+"):
                self.take()
                arg = self.unary()
                return Neg(arg) if tok[1] == "-" else arg
            return self.atom()
        finally:
            self.depth -= 1

    def atom(self) -> Expr:
        kind, value, pos = self.take()
        if kind == "num":
            return Num(float(value))
        if value == "(":
            inner = self.expression()
            self.take(")")
            return inner
        if kind != "name":
            raise ExpressionError(f"unexpected {value!r} at {pos} in {self.text!r}")
        nxt = self.peek()
        if nxt is not None and nxt[1] == "(":
            if value not in FUNCTIONS:
                raise ExpressionError(f"unknown function {value!r} in {self.text!r} (known: {', '.join(FUNCTIONS)})")
            self.take("(")
            args = [self.expression()]
            while self.peek() is not None and self.peek()[1] == ",":  # type: ignore[index]
                self.take(",")
                args.append(self.expression())
            self.take(")")
            arity = FUNCTIONS[value][0]
            if len(args) != arity:
                raise ExpressionError(f"{value}() takes {arity} argument(s), got {len(args)} in {self.text!r}")
            return Call(value, tuple(args))
        path: list[str | int] = [value]
        while (tok := self.peek()) is not None and tok[1] in (".", "["):
            self.take()
            if tok[1] == ".":
                kind, name, pos = self.take()
                if kind != "name":
                    raise ExpressionError(f"expected a field name at {pos} in {self.text!r}, found {name!r}")
                path.append(name)
            else:
                kind, number, pos = self.take()
                if kind != "num" or not number.isdigit() or len(number) > 9:
                    raise ExpressionError(f"an index must be a whole number below 10**9, at {pos} in {self.text!r}")
                path.append(int(number))
                self.take("]")
        return Field(tuple(path))


def _shown(text: str) -> str:
    return repr(text) if len(text) <= 60 else repr(text[:57] + "...")


def parse(text: str) -> Expr:
    """Parse a field expression; :class:`ExpressionError` says what is wrong and where."""
    if not isinstance(text, str) or not text.strip():
        raise ExpressionError(f"an expression must be a non-empty string, got {text!r}")
    if len(text) > MAX_CHARS:
        raise ExpressionError(f"an expression of {len(text)} characters, more than {MAX_CHARS}: {_shown(text)}")
    p = _Parser(text)
    out = p.expression()
    extra = p.peek()
    if extra is not None:
        raise ExpressionError(f"unexpected {extra[1]!r} at {extra[2]} in {text!r}")
    return out


#: How a sampling plan writes a column's candidate expressions in one string (``"twist.linear.x | linear.x"``):
#: the first whose fields the message has is used. The grammar has no ``|``, so the separator cannot clash.
CANDIDATE_SEPARATOR = " | "


def join_candidates(expressions: Sequence[str]) -> str:
    """Candidate expressions as the one string a sampling plan stores."""
    return CANDIDATE_SEPARATOR.join(expressions)


def split_candidates(text: str) -> tuple[str, ...]:
    """A sampling plan's column string back into its candidate expressions, in order."""
    return tuple(text.split(CANDIDATE_SEPARATOR))


class ColumnReader:
    """A stream's columns read from decoded messages on the chair: each column's candidate expressions (the
    sampling plan's ``"a | b"``) tried in order, the first that the message type answers kept for the rest."""

    def __init__(self, columns: Mapping[str, str]) -> None:
        self._candidates = {c: tuple(parse(e) for e in split_candidates(text)) for c, text in columns.items()}
        self._chosen: dict[str, Expr | None] = {}

    def read(self, message: Any) -> dict[str, float]:
        """Every column the message answers (columns none of whose candidates apply are left out)."""
        out: dict[str, float] = {}
        for column, candidates in self._candidates.items():
            chosen = self._chosen.get(column)
            if chosen is not None:
                value = _try(chosen, message)
                if value is not None:
                    out[column] = value
                continue
            for expr in candidates:
                value = _try(expr, message)
                if value is not None:
                    self._chosen[column] = expr
                    out[column] = value
                    break
        return out


def _try(expr: Expr, message: Any) -> float | None:
    try:
        return expr.evaluate(message)
    except (AttributeError, KeyError, IndexError, TypeError, ValueError):
        return None
