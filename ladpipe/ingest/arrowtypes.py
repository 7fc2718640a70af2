"""Arrow types of ROS messages: scalars as columns, nested messages as structs, arrays as lists, byte arrays
(``uint8[]``, ``char[]``: image pixels, point clouds, any blob) as binary, one value per message."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from rosbags.interfaces import Nodetype
from rosbags.typesys.store import Typestore

__all__ = ["BYTE_BASES", "PRIMITIVES", "arrow_type", "from_numpy", "message_fields", "schema_json", "struct_type"]

PRIMITIVES: dict[str, pa.DataType] = {
    "bool": pa.bool_(),
    "byte": pa.int8(),
    "char": pa.uint8(),
    "int8": pa.int8(),
    "int16": pa.int16(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "uint8": pa.uint8(),
    "uint16": pa.uint16(),
    "uint32": pa.uint32(),
    "uint64": pa.uint64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "string": pa.string(),
    "wstring": pa.string(),
}

#: Primitives whose arrays are stored as Arrow binary rather than a list of integers: a blob of bytes is read
#: whole (an image, a point cloud), and a list would add an offset and a validity slot per byte.
BYTE_BASES = ("uint8", "char")


def from_numpy(values: npt.NDArray[Any], typ: pa.DataType) -> pa.Array:
    """A 1-D numpy array of ``typ``'s width as an Arrow array without nulls, sharing its memory.

    ``pa.array`` does the same but first checks for masked arrays, importing ``numpy.ma`` (~0.1 s).
    Booleans (any nonzero is true) are packed into Arrow's bitmap.
    """
    n = len(values)
    if typ == pa.bool_():
        data = np.packbits(np.asarray(values) != 0, bitorder="little")
    else:
        data = np.ascontiguousarray(values)
        assert data.dtype.itemsize * 8 == typ.bit_width, (data.dtype, typ)
    return pa.Array.from_buffers(typ, n, [None, pa.py_buffer(data)])


def message_fields(store: Typestore, typename: str) -> list[tuple[str, Any]]:
    """The ``(name, desc)`` field list of a registered type."""
    return list(store.fielddefs[typename][1])


def arrow_type(store: Typestore, desc: Any) -> pa.DataType:
    """The Arrow type of one field description (rosbags ``FieldDesc``)."""
    node, detail = desc
    if node == Nodetype.BASE:
        name = detail[0]
        if name not in PRIMITIVES:
            raise KeyError(f"unsupported primitive {name}")
        return PRIMITIVES[name]
    if node == Nodetype.NAME:
        return struct_type(store, detail)
    sub = detail[0]
    if sub[0] == Nodetype.BASE and sub[1][0] in BYTE_BASES:
        return pa.binary()
    return pa.list_(arrow_type(store, sub))


def struct_type(store: Typestore, typename: str) -> pa.StructType:
    """The Arrow struct of a message type."""
    return pa.struct(
        [pa.field(name, arrow_type(store, desc)) for name, desc in message_fields(store, typename)]
    )


def _type_json(t: pa.DataType) -> Any:
    if pa.types.is_struct(t):
        return {"struct": [{"name": f.name, "type": _type_json(f.type)} for f in t]}
    if pa.types.is_list(t):
        return {"list": _type_json(t.value_type)}
    return str(t)


def schema_json(schema: pa.Schema, *, msgtype: str, version: int) -> dict[str, Any]:
    """A raw topic table's schema as JSON (what ``schemas/raw/<type>.json`` holds)."""
    return {
        "msgtype": msgtype,
        "schema_version": version,
        "columns": [{"name": f.name, "type": _type_json(f.type), "nullable": f.nullable} for f in schema],
    }
