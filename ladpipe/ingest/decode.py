"""Raw messages of one topic -> an Arrow table: bulk numpy layouts where they hold, rosbags elsewhere."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pyarrow as pa
from rosbags.typesys.store import Typestore

from ladpipe.ingest.arrowtypes import from_numpy, struct_type
from ladpipe.ingest.bulk import (
    Plan,
    UnplannableError,
    all_match,
    decode_matrix,
    matches,
    plan,
)
from ladpipe.ingest.generic import GenericDecoder

__all__ = ["DecodeFailureError", "TopicDecoder", "raw_schema"]

TIME_FIELDS = [pa.field("log_time_ns", pa.int64(), nullable=False), pa.field("stamp_ns", pa.int64())]
_MAX_LAYOUTS = 16


class DecodeFailureError(Exception):
    """A message that neither path can decode with its definition."""


def raw_schema() -> pa.Schema:
    """The schema of a topic kept as raw bytes (its definition does not match its messages)."""
    return pa.schema([*TIME_FIELDS, pa.field("raw", pa.binary())])


class TopicDecoder:
    """Decodes batches of one message type into tables with ``log_time_ns``, ``stamp_ns`` and the fields."""

    def __init__(self, store: Typestore, typename: str, *, cdr: bool) -> None:
        self.store, self.typename, self.cdr = store, typename, cdr
        self.struct = struct_type(store, typename)
        self.schema = pa.schema([*TIME_FIELDS, *self.struct])
        self.raw = False
        self._generic = GenericDecoder(store, typename, cdr=cdr)
        self._plans: dict[int, Plan] = {}
        header = self.struct.get_field_index("header")
        self._stamp = header >= 0 and str(store.fielddefs[typename][1][header][1][1]) == "std_msgs/msg/Header"
        self.bulk_rows = 0
        self.decoded_any = False
        self.dropped = 0
        self.drop_reason = ""

    def to_raw(self) -> None:
        """Keep this topic's messages as raw bytes from now on."""
        self.raw = True
        self.schema = raw_schema()

    def decode(
        self, data: npt.NDArray[np.uint8], length: npt.NDArray[np.int64], time: npt.NDArray[np.int64]
    ) -> pa.Table:
        """Decode the messages ``data`` holds back to back (``length`` each) received at ``time``."""
        n = len(length)
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(length, out=offsets[1:])
        if self.raw:
            arr = pa.Array.from_buffers(
                pa.binary(),
                n,
                [None, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(np.ascontiguousarray(data))],
            )
            return pa.Table.from_arrays([_times(time), pa.nulls(n, pa.int64()), arr], schema=self.schema)
        if self.struct.num_fields == 0:
            return pa.Table.from_arrays(
                [_times(time), pa.nulls(n, pa.int64())], schema=self.schema
            )
        return self._table(self._decode(data, offsets, length), time)

    def decode_rows(self, segs: list[npt.NDArray[np.uint8]], time: npt.NDArray[np.int64]) -> pa.Table:
        """Decode messages of one size given as ``(n_i, size)`` row matrices, in order.

        When every row fits the layout already planned for that size, the columns are gathered straight
        from the matrices (no concatenation first); otherwise this is :meth:`decode` on the joined rows.
        """
        size = segs[0].shape[1]
        cached = self._plans.get(size)
        if not self.raw and self.struct.num_fields and cached is not None and all_match(cached, segs):
            try:
                values = decode_matrix(cached, segs)
            except UnplannableError:
                pass
            else:
                self.bulk_rows += len(values)
                return self._table(values, time)
        data = segs[0].reshape(-1) if len(segs) == 1 else np.concatenate([m.reshape(-1) for m in segs])
        return self.decode(data, np.full(len(time), size, dtype=np.int64), time)

    def _table(self, values: pa.StructArray, time: npt.NDArray[np.int64]) -> pa.Table:
        """The table of decoded rows; rows that did not decode (null, see :meth:`_generic_decode`) left out."""
        if values.null_count == len(values) and not self.decoded_any:
            raise DecodeFailureError(self.drop_reason)  # none ever decoded: the definition is wrong
        if values.null_count:
            keep = values.is_valid()
            self.dropped += values.null_count
            values = values.filter(keep)
            assert isinstance(values, pa.StructArray)
            time = time[keep.to_numpy(zero_copy_only=False)]
        if len(values):
            self.decoded_any = True
        stamp = self._stamps(values) if self._stamp else pa.nulls(len(values), pa.int64())
        columns = [_times(time), stamp, *values.flatten()]
        return pa.Table.from_arrays(columns, schema=self.schema)

    def _stamps(self, values: pa.StructArray) -> pa.Array:
        stamp = values.field("header").field("stamp")
        sec = np.asarray(stamp.field(0).to_numpy(zero_copy_only=False), dtype=np.int64)
        nsec = np.asarray(stamp.field(1).to_numpy(zero_copy_only=False), dtype=np.int64)
        return _times(sec * 1_000_000_000 + nsec)

    def _decode(
        self, data: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64], length: npt.NDArray[np.int64]
    ) -> pa.StructArray:
        n = len(length)
        if n and int(length.min()) == int(length.max()):
            size = int(length[0])
            if size:
                return self._uniform(data.reshape(n, size))
        sizes, inverse = np.unique(length, return_inverse=True)
        parts: list[tuple[npt.NDArray[np.int64], pa.StructArray]] = []
        for k, size in enumerate(sizes.tolist()):
            rows = np.flatnonzero(inverse == k)
            if size == 0:
                parts.append((rows, self._generic_rows(data, offsets, rows)))
                continue
            matrix = data[offsets[rows][:, None] + np.arange(size)]
            parts.append((rows, self._uniform(matrix)))
        return _reassemble(parts, n)

    def _uniform(self, matrix: npt.NDArray[np.uint8]) -> pa.StructArray:
        """Rows of one size: bulk layouts (several if lengths inside differ), the generic path otherwise."""
        size = matrix.shape[1]
        remaining = np.arange(len(matrix))
        parts: list[tuple[npt.NDArray[np.int64], pa.StructArray]] = []
        try:
            while len(remaining) and len(parts) < _MAX_LAYOUTS:
                sub = matrix if len(remaining) == len(matrix) else matrix[remaining]
                cached = self._plans.get(size)
                ok = matches(cached, sub) if cached is not None else None
                if cached is not None and ok is not None and ok[0]:
                    p = cached
                else:
                    p = plan(self.store, self.typename, sub[0].tobytes(), cdr=self.cdr)
                    ok = matches(p, sub)
                self._plans[size] = p
                parts.append((remaining[ok], decode_matrix(p, sub if bool(ok.all()) else sub[ok])))
                self.bulk_rows += int(ok.sum())
                remaining = remaining[~ok]
        except UnplannableError:
            pass
        if len(remaining):
            raws = [matrix[i].tobytes() for i in remaining.tolist()]
            parts.append((remaining, self._generic_decode(raws)))
        return _reassemble(parts, len(matrix))

    def _generic_rows(
        self, data: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64], rows: npt.NDArray[np.int64]
    ) -> pa.StructArray:
        raws = [data[offsets[i] : offsets[i + 1]].tobytes() for i in rows.tolist()]
        return self._generic_decode(raws)

    def _generic_decode(self, raws: list[bytes]) -> pa.StructArray:
        """Decode one by one with rosbags; a message that does not decode becomes a null row (dropped).

        When no message of a topic ever decodes, the definition rather than one message is wrong:
        :meth:`_table` then raises :class:`DecodeFailureError` and the topic is kept raw.
        """
        try:
            return self._generic.decode(raws, self.struct)
        except Exception as err:  # rosbags raises many kinds; each message is retried alone below
            first = err
        rows: list[dict[str, object] | None] = []
        for raw in raws:
            try:
                [row] = self._generic.rows([raw])
            except Exception as err:
                rows.append(None)
                first = err
            else:
                rows.append(row)
        if not self.drop_reason:
            self.drop_reason = f"{type(first).__name__}: {str(first).splitlines()[0] if str(first) else ''}"
        out = pa.array(rows, type=self.struct)
        assert isinstance(out, pa.StructArray)
        return out


def _times(ns: npt.NDArray[np.int64]) -> pa.Array:
    return from_numpy(np.asarray(ns, dtype=np.int64), pa.int64())


def _reassemble(parts: list[tuple[npt.NDArray[np.int64], pa.StructArray]], n: int) -> pa.StructArray:
    """Put decoded parts (each with its row numbers) back into row order."""
    if len(parts) == 1 and len(parts[0][0]) == n:
        return parts[0][1]
    rows = np.concatenate([r for r, _ in parts])
    merged = pa.concat_arrays([a for _, a in parts])
    out = merged.take(pa.array(np.argsort(rows, kind="stable")))
    assert isinstance(out, pa.StructArray)
    return out
