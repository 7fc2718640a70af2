"""Field expressions (``ladpipe.runtime.fields``) compiled to polars expressions over an ingested topic table.

A field path resolves to a flat column of the same name (dotted or with ``_``), or walks nested structs, and an
index takes one element of a list column (null past its end). Booleans count as 0/1 in arithmetic. The chair
evaluates the same parsed tree on decoded messages, so both read a message alike.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import Any

import polars as pl

from ladpipe.runtime.fields import Call, Compare, Expr, Field, Neg, Num, Op

__all__ = ["NotANumberError", "compile_expr", "field_paths", "is_number", "resolve_field"]


class NotANumberError(ValueError):
    """A field that an expression uses as a number holds text, bytes, a list or a nested message."""


def is_number(dtype: Any) -> bool:
    """Whether a column of ``dtype`` can be used as a number (booleans count as 0/1; all-null columns too)."""
    return bool(dtype.is_numeric()) or dtype in (pl.Boolean, pl.Null)


def resolve_field(schema: pl.Schema, field: Field) -> pl.Expr | None:
    """A column expression for ``field`` in a frame with ``schema``, or ``None`` where it is not there."""
    found = _resolve(schema, field)
    return None if found is None else found[0]


def _resolve(schema: pl.Schema, field: Field) -> tuple[pl.Expr, Any] | None:
    """``field``'s column expression and its type."""
    names = [p for p in field.path if isinstance(p, str)]
    if len(names) == len(field.path):
        dotted = ".".join(names)
        for flat in (dotted, dotted.replace(".", "_")):
            if flat in schema:
                return pl.col(flat), schema[flat]
    head = field.path[0]
    if not isinstance(head, str) or head not in schema:
        return None
    expr = pl.col(head)
    dtype: Any = schema[head]
    for part in field.path[1:]:
        if isinstance(part, int):
            if not isinstance(dtype, pl.List | pl.Array):
                return None
            expr = expr.list.get(part, null_on_oob=True) if isinstance(dtype, pl.List) else expr.arr.get(
                part, null_on_oob=True
            )
            dtype = dtype.inner
            continue
        if not isinstance(dtype, pl.Struct):
            return None
        fields = {f.name: f.dtype for f in dtype.fields}
        if part not in fields:
            return None
        expr = expr.struct.field(part)
        dtype = fields[part]
    return expr, dtype


_BINARY: dict[str, Callable[[pl.Expr, pl.Expr], pl.Expr]] = {
    "+": operator.add,
    "-": operator.sub,
    "*": operator.mul,
    "/": operator.truediv,
    "<": operator.lt,
    "<=": operator.le,
    ">": operator.gt,
    ">=": operator.ge,
    "==": operator.eq,
    "!=": operator.ne,
}
_CALLS: dict[str, Callable[..., pl.Expr]] = {
    "atan2": pl.arctan2,
    "hypot": lambda a, b: (a * a + b * b).sqrt(),
    "abs": lambda a: a.abs(),
    "isfinite": lambda a: a.is_finite().fill_null(False),
    "min": pl.min_horizontal,
    "max": pl.max_horizontal,
}


def compile_expr(expr: Expr, schema: pl.Schema) -> pl.Expr | None:
    """``expr`` as a polars expression over ``schema`` (``None`` where a field it reads is missing): a bare
    field keeps its column's type; operands of arithmetic, comparisons and functions are Float64 (booleans as
    0/1), comparisons and ``isfinite`` give booleans. An operand field that is not a number raises
    :class:`NotANumberError`."""
    if isinstance(expr, Field):
        return resolve_field(schema, expr)
    if isinstance(expr, Num):
        return pl.lit(expr.value, dtype=pl.Float64)
    for child in _children(expr):
        found = _resolve(schema, child) if isinstance(child, Field) else None
        if found is not None and not is_number(found[1]):
            raise NotANumberError(f"'{child}' is a {found[1]} field, not a number")
    args = [compile_expr(a, schema) for a in _children(expr)]
    if any(a is None for a in args):
        return None
    x = [a.cast(pl.Float64) for a in args if a is not None]
    if isinstance(expr, Neg):
        return -x[0]
    if isinstance(expr, Op | Compare):
        return _BINARY[expr.op](x[0], x[1])
    if isinstance(expr, Call):
        return _CALLS[expr.name](*x)
    raise TypeError(f"not an expression node: {expr!r}")


def _children(expr: Expr) -> tuple[Expr, ...]:
    if isinstance(expr, Neg):
        return (expr.arg,)
    if isinstance(expr, Op | Compare):
        return (expr.left, expr.right)
    if isinstance(expr, Call):
        return expr.args
    return ()


def field_paths(schema: pl.Schema, depth: int = 4) -> list[str]:
    """The field paths a topic table offers (nested structs walked; lists marked ``[i]``), for error messages."""
    out: list[str] = []

    def walk(prefix: str, dtype: Any, level: int) -> None:
        if isinstance(dtype, pl.Struct) and level < depth:
            for f in dtype.fields:
                walk(f"{prefix}.{f.name}", f.dtype, level + 1)
        elif isinstance(dtype, pl.List | pl.Array):
            out.append(f"{prefix}[i]")
        else:
            out.append(prefix)

    for name, dtype in schema.items():
        if name in ("log_time_ns", "stamp_ns"):
            continue
        walk(name, dtype, 0)
    return out
