"""The generic path: any type, one message at a time, through rosbags' deserialisers."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pyarrow as pa
from rosbags.interfaces import Nodetype
from rosbags.typesys.base import normalize_fieldname
from rosbags.typesys.store import Typestore

from ladpipe.ingest.arrowtypes import BYTE_BASES, message_fields

__all__ = ["GenericDecoder"]

Convert = Callable[[Any], Any]


def _identity(value: Any) -> Any:
    return value


def _tolist(value: Any) -> Any:
    return value.tolist() if isinstance(value, np.ndarray) else list(value)


def _tobytes(value: Any) -> bytes:
    return value.tobytes() if isinstance(value, np.ndarray) else bytes(value)


class GenericDecoder:
    """Deserialises messages of one type with rosbags and converts them to Arrow structs."""

    def __init__(self, store: Typestore, typename: str, *, cdr: bool) -> None:
        self.store, self.typename = store, typename
        self._des = store.deserialize_cdr if cdr else store.deserialize_ros1
        self._cache: dict[str, Convert] = {}
        self._root = self._struct(typename)

    def _field(self, desc: Any) -> Convert:
        node, detail = desc
        if node == Nodetype.BASE:
            return _identity
        if node == Nodetype.NAME:
            return self._struct(detail)
        sub = detail[0]
        if sub[0] == Nodetype.BASE:
            return _tobytes if sub[1][0] in BYTE_BASES else _tolist
        inner = self._field(sub)
        return lambda seq: [inner(x) for x in seq]

    def _struct(self, typename: str) -> Convert:
        if typename in self._cache:
            return self._cache[typename]
        fields = [
            (name, normalize_fieldname(name), self._field(desc))
            for name, desc in message_fields(self.store, typename)
        ]

        def convert(msg: Any) -> dict[str, Any]:
            return {name: conv(getattr(msg, attr)) for name, attr, conv in fields}

        self._cache[typename] = convert
        return convert

    def rows(self, raws: Sequence[bytes | memoryview]) -> list[dict[str, Any]]:
        """Deserialise each raw message into a plain dict (raises rosbags' errors unchanged)."""
        return [self._root(self._des(raw, self.typename)) for raw in raws]

    def decode(self, raws: Sequence[bytes | memoryview], arrow: pa.StructType) -> pa.StructArray:
        """Deserialise and convert to one struct array of type ``arrow``."""
        out = pa.array(self.rows(raws), type=arrow)
        assert isinstance(out, pa.StructArray)
        return out
