"""Bulk decoding with numpy: many messages of one layout, decoded column by column over the raw bytes.

Given the lengths of its strings and sequences, every ROS message has a fixed layout. :func:`plan` walks one
message and records the offset of every leaf plus the offset and value of every length prefix; every message
of the same size whose length prefixes hold the same values shares that layout, so each leaf becomes one
strided numpy view over an ``(n, size)`` byte matrix. CDR alignment counts from byte 4 (after the
encapsulation header); ROS 1 has no padding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

from ladpipe.ingest.arrowtypes import BYTE_BASES, PRIMITIVES, arrow_type, from_numpy, message_fields, struct_type

__all__ = ["Plan", "UnplannableError", "decode_matrix", "plan"]

DTYPES: dict[str, str] = {
    "bool": "u1",
    "byte": "i1",
    "char": "u1",
    "int8": "i1",
    "int16": "<i2",
    "int32": "<i4",
    "int64": "<i8",
    "uint8": "u1",
    "uint16": "<u2",
    "uint32": "<u4",
    "uint64": "<u8",
    "float32": "<f4",
    "float64": "<f8",
}
SIZES: dict[str, int] = {k: np.dtype(v).itemsize for k, v in DTYPES.items()}
MAX_NODES = 4096


class UnplannableError(Exception):
    """This message cannot be decoded in bulk (unsupported primitive, big-endian, malformed, too large)."""


@dataclass(frozen=True)
class Prim:
    """A scalar primitive at ``off``."""

    off: int
    base: str


@dataclass(frozen=True)
class Arr:
    """``count`` primitives at ``off`` (a fixed array or a sequence)."""

    off: int
    base: str
    count: int


@dataclass(frozen=True)
class Str:
    """A string's ``size`` bytes at ``off`` (without the CDR terminator)."""

    off: int
    size: int


@dataclass(frozen=True)
class Struct:
    """A nested message."""

    names: tuple[str, ...]
    children: tuple[Node, ...]


@dataclass(frozen=True)
class Items:
    """A list of strings or messages, one node per element."""

    items: tuple[Node, ...]
    arrow: pa.DataType


Node = Prim | Arr | Str | Struct | Items


@dataclass(frozen=True)
class Plan:
    """The layout of one message: its root struct, total size, and the length prefixes that fix it."""

    root: Struct
    size: int
    checks: tuple[tuple[int, int], ...]
    arrow: pa.StructType


class _Walker:
    """Walks one message along its definition, recording offsets."""

    def __init__(self, store: Typestore, row: bytes, *, cdr: bool) -> None:
        self.store, self.row, self.cdr = store, row, cdr
        self.checks: list[tuple[int, int]] = []
        self.nodes = 0

    def align(self, pos: int, size: int) -> int:
        if not self.cdr or size == 1:
            return pos
        return pos + (-(pos - 4) % size)

    def u32(self, pos: int) -> int:
        if pos + 4 > len(self.row):
            raise UnplannableError("message shorter than its layout")
        value = int.from_bytes(self.row[pos : pos + 4], "little")
        self.checks.append((pos, value))
        return value

    def string(self, pos: int) -> tuple[Str, int]:
        pos = self.align(pos, 4)
        n = self.u32(pos)
        if self.cdr and n < 1:
            raise UnplannableError("CDR string without terminator")
        pos += 4
        if pos + n > len(self.row):
            raise UnplannableError("string runs past the message")
        return Str(pos, n - 1 if self.cdr else n), pos + n

    def field(self, desc: Any, pos: int) -> tuple[Node, int]:
        self.nodes += 1
        if self.nodes > MAX_NODES:
            raise UnplannableError("too many elements for a bulk layout")
        node, detail = desc
        if node == Nodetype.BASE:
            name = detail[0]
            if name == "string":
                return self.string(pos)
            if name not in DTYPES:
                raise UnplannableError(f"primitive {name}")
            pos = self.align(pos, SIZES[name])
            return Prim(pos, name), pos + SIZES[name]
        if node == Nodetype.NAME:
            return self.struct(detail, pos)
        sub, count = detail
        if node == Nodetype.SEQUENCE:
            pos = self.align(pos, 4)
            count = self.u32(pos)
            pos += 4
        if sub[0] == Nodetype.BASE and sub[1][0] in DTYPES:
            size = SIZES[sub[1][0]]
            if count:
                pos = self.align(pos, size)
            end = pos + size * count
            if end > len(self.row):
                raise UnplannableError("array runs past the message")
            return Arr(pos, sub[1][0], count), end
        items: list[Node] = []
        for _ in range(count):
            item, pos = self.field(sub, pos)
            items.append(item)
        return Items(tuple(items), arrow_type(self.store, sub)), pos

    def struct(self, typename: str, pos: int) -> tuple[Struct, int]:
        names: list[str] = []
        children: list[Node] = []
        for name, desc in message_fields(self.store, typename):
            child, pos = self.field(desc, pos)
            names.append(name)
            children.append(child)
        return Struct(tuple(names), tuple(children)), pos


def plan(store: Typestore, typename: str, row: bytes, *, cdr: bool) -> Plan:
    """The layout of ``row`` (one raw message); raises :class:`UnplannableError` if it has none."""
    if cdr and (len(row) < 4 or row[0] != 0 or row[1] != 1):
        raise UnplannableError("not little-endian CDR")
    walker = _Walker(store, row, cdr=cdr)
    root, end = walker.struct(typename, 4 if cdr else 0)
    slack = len(row) - end
    if slack < 0 or slack > (3 if cdr else 0):
        raise UnplannableError("message size does not match its definition")
    return Plan(root, len(row), tuple(walker.checks), struct_type(store, typename))


Segments = Sequence[npt.NDArray[np.uint8]]
"""``(n_i, size)`` byte matrices of messages of one size, decoded as one (rows of the first, then the next)."""


def matches(p: Plan, matrix: npt.NDArray[np.uint8]) -> npt.NDArray[np.bool_]:
    """Which rows of ``matrix`` (all ``p.size`` long) share the layout ``p``."""
    return _matches(p, [matrix])


def all_match(p: Plan, segs: Segments) -> bool:
    """Whether every row of the segments (all ``p.size`` long) has the layout ``p``."""
    return all(bool(_matches(p, [m]).all()) for m in segs)


def _matches(p: Plan, segs: Segments) -> npt.NDArray[np.bool_]:
    ok = np.ones(sum(len(m) for m in segs), dtype=bool)
    for off, value in p.checks:
        ok &= _column(segs, off, "<u4") == value
    return ok


def _field(segs: Segments, off: int, size: int) -> npt.NDArray[np.uint8]:
    """Bytes ``off:off + size`` of every row, as one ``(n, size)`` matrix (one copy, or a view of one)."""
    if len(segs) == 1:
        return segs[0][:, off : off + size]
    return np.concatenate([m[:, off : off + size] for m in segs])


def _column(segs: Segments, off: int, dtype: str) -> npt.NDArray[Any]:
    """One scalar per row at byte ``off``, copied once from the strided rows (numpy copes with misalignment)."""
    block = _field(segs, off, np.dtype(dtype).itemsize)
    view: npt.NDArray[Any] = block.view(dtype).reshape(len(block))
    return view.copy() if len(segs) == 1 else view


def _offsets(sizes: list[int], n: int) -> npt.NDArray[np.int32]:
    """List offsets for ``n`` rows whose elements, in row-major order, are ``sizes`` long each."""
    if len(set(sizes)) <= 1:
        return np.arange(n * len(sizes) + 1, dtype=np.int32) * (sizes[0] if sizes else 0)
    out = np.zeros(n * len(sizes) + 1, dtype=np.int64)
    np.cumsum(np.tile(np.asarray(sizes, dtype=np.int64), n), out=out[1:])
    if int(out[-1]) >= 2**31:
        raise UnplannableError("list too long for 32-bit offsets")
    return out.astype(np.int32)


def _values(nodes: list[Node], segs: Segments, arrow: pa.DataType) -> pa.Array:  # noqa: PLR0911  one exit per node kind
    """Decode like-typed nodes (the same field of each list element) into one array, row-major.

    ``segs`` are row matrices decoded as one (rows of the first, then the next). For ``n`` rows and ``k``
    nodes the result has ``n * k`` entries: row 0's nodes in order, then row 1's. Only numpy copies and
    Arrow buffers: no Arrow compute kernels.
    """
    n, k = sum(len(m) for m in segs), len(nodes)
    if k == 0 or n == 0:
        return pa.array([], type=arrow)
    head = nodes[0]
    if isinstance(head, Prim):
        dtype = DTYPES[head.base]
        cols = [_column(segs, node.off, dtype) for node in nodes]  # type: ignore[union-attr]
        flat = cols[0] if k == 1 else np.stack(cols, axis=1).reshape(-1)
        return from_numpy(flat, PRIMITIVES[head.base])
    if isinstance(head, Arr):
        dtype, item = DTYPES[head.base], SIZES[head.base]
        arrs: list[Arr] = nodes  # type: ignore[assignment]
        blocks = [_field(segs, a.off, item * a.count) for a in arrs]
        data = np.ascontiguousarray(blocks[0] if k == 1 else np.concatenate(blocks, axis=1))
        if head.base in BYTE_BASES:
            offsets = _offsets([a.count for a in arrs], n)
            return pa.Array.from_buffers(pa.binary(), n * k, [None, pa.py_buffer(offsets), pa.py_buffer(data)])
        flat = data.view(dtype).reshape(-1)
        values = from_numpy(flat, PRIMITIVES[head.base])
        return pa.ListArray.from_arrays(from_numpy(_offsets([a.count for a in arrs], n), pa.int32()), values)
    if isinstance(head, Str):
        strs: list[Str] = nodes  # type: ignore[assignment]
        blocks = [_field(segs, s.off, s.size) for s in strs]
        data = np.ascontiguousarray(blocks[0] if k == 1 else np.concatenate(blocks, axis=1))
        offsets = _offsets([s.size for s in strs], n)
        arr = pa.Array.from_buffers(pa.string(), n * k, [None, pa.py_buffer(offsets), pa.py_buffer(data)])
        arr.validate(full=True)
        return arr
    if isinstance(head, Struct):
        assert isinstance(arrow, pa.StructType)
        structs: list[Struct] = nodes  # type: ignore[assignment]
        children = [
            _values([s.children[i] for s in structs], segs, arrow.field(i).type)
            for i in range(len(head.names))
        ]
        return pa.StructArray.from_arrays(children, fields=list(arrow))
    lists: list[Items] = nodes  # type: ignore[assignment]
    inner = [item for lst in lists for item in lst.items]
    offsets = _offsets([len(lst.items) for lst in lists], n)
    return pa.ListArray.from_arrays(from_numpy(offsets, pa.int32()), _values(inner, segs, head.arrow))


def decode_matrix(p: Plan, matrix: npt.NDArray[np.uint8] | Segments) -> pa.StructArray:
    """Decode messages sharing layout ``p`` into one struct array.

    ``matrix`` is an ``(n, p.size)`` byte matrix, or segments decoded as one (no concatenation first).
    """
    segs = [matrix] if isinstance(matrix, np.ndarray) else matrix
    try:
        out = _values([p.root], segs, p.arrow)
    except pa.ArrowInvalid as err:  # invalid UTF-8 in a string field
        raise UnplannableError(str(err)) from err
    assert isinstance(out, pa.StructArray)
    return out
