"""Property: for any message layout, the bulk numpy path decodes exactly what rosbags deserialises."""

from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from ladpipe.ingest.decode import TopicDecoder
from ladpipe.ingest.generic import GenericDecoder
from tests.helpers.logs import same

PRIMS = {
    "bool": st.booleans(),
    "int8": st.integers(-128, 127),
    "uint8": st.integers(0, 255),
    "int16": st.integers(-(2**15), 2**15 - 1),
    "uint16": st.integers(0, 2**16 - 1),
    "int32": st.integers(-(2**31), 2**31 - 1),
    "uint32": st.integers(0, 2**32 - 1),
    "int64": st.integers(-(2**63), 2**63 - 1),
    "uint64": st.integers(0, 2**64 - 1),
    "float32": st.floats(width=32, allow_nan=False),
    "float64": st.floats(allow_nan=False),
    "string": st.text(max_size=6),
}
NUMPY = {
    "bool": np.bool_,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}
KINDS = st.sampled_from(["scalar", "array", "sequence"])
FIELD = st.tuples(st.sampled_from(sorted(PRIMS)), KINDS, st.integers(1, 3))


def _definition(fields: list[tuple[str, str, int]], nested: bool) -> tuple[str, str]:
    lines = []
    for i, (base, kind, n) in enumerate(fields):
        suffix = {"scalar": "", "array": f"[{n}]", "sequence": "[]"}[kind]
        lines.append(f"{base}{suffix} f{i}")
    inner = "\n".join(lines) + "\n"
    outer = "uint8 pad\nprop_msgs/Inner inner\nprop_msgs/Inner[] items\nfloat64 tail\n" if nested else inner
    return inner, outer


def _value(draw: st.DrawFn, base: str, kind: str, n: int) -> Any:
    if kind == "scalar":
        return draw(PRIMS[base])
    count = n if kind == "array" else draw(st.integers(0, 3))
    vals = [draw(PRIMS[base]) for _ in range(count)]
    return vals if base == "string" else np.array(vals, dtype=NUMPY[base])


@st.composite
def case(draw: st.DrawFn) -> tuple[str, str, int, list[list[Any]], bool]:
    fields = draw(st.lists(FIELD, min_size=1, max_size=5))
    nested = draw(st.booleans())
    inner, outer = _definition(fields, nested)
    rows = []
    for _ in range(draw(st.integers(1, 6))):
        vals = [_value(draw, b, k, n) for b, k, n in fields]
        items = [[_value(draw, b, k, n) for b, k, n in fields] for _ in range(draw(st.integers(0, 2)))]
        rows.append([vals, items])
    return inner, outer, len(fields), rows, nested


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case(), st.booleans(), st.booleans())
def test_bulk_equals_rosbags(
    c: tuple[str, str, int, list[list[Any]], bool], ros1: bool, uniform: bool
) -> None:
    inner, outer, _nfields, rows, nested = c
    ts = get_typestore(Stores.EMPTY)
    ts.register(
        {
            **get_types_from_msg(inner, "prop_msgs/msg/Inner"),
            **get_types_from_msg(outer, "prop_msgs/msg/Outer"),
        }
    )
    T = ts.types
    if uniform:  # the same message many times: the layout repeats, so the bulk path must take it
        rows = [rows[0]] * 5

    def make(vals: list[Any]) -> Any:
        return T["prop_msgs/msg/Inner"](**{f"f{i}": v for i, v in enumerate(vals)})

    msgs = []
    for vals, items in rows:
        if nested:
            msgs.append(
                T["prop_msgs/msg/Outer"](pad=7, inner=make(vals), items=[make(x) for x in items], tail=1.5)
            )
        else:
            msgs.append(make(vals))
    typ = "prop_msgs/msg/Outer" if nested else "prop_msgs/msg/Inner"
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    raws = [bytes(ser(m, typ)) for m in msgs]
    data = np.frombuffer(b"".join(raws), dtype=np.uint8)
    length = np.array([len(r) for r in raws], dtype=np.int64)
    decoder = TopicDecoder(ts, typ, cdr=not ros1)
    table = decoder.decode(data, length, np.arange(len(raws), dtype=np.int64))
    reference = GenericDecoder(ts, typ, cdr=not ros1).rows(raws)
    got = table.drop_columns(["log_time_ns", "stamp_ns"]).to_pylist()
    for g, r in zip(got, reference, strict=True):
        diffs = list(same(g, r))
        assert not diffs, diffs[:3]
    if uniform:
        assert decoder.bulk_rows == len(raws)
    assert isinstance(table, pa.Table)
