"""Logs cut at every record boundary and inside every record, and single bytes flipped in record headers.

Each cut log is opened through the reader ingest, inspect and replay share (``inspect_log``): every message
whose record lies complete before the cut (or, for compressed chunks, in a complete chunk) must be kept,
each one exactly as in the whole log; anything else must be one clean :class:`LadpipeError`.
"""

from __future__ import annotations

import struct
from collections import Counter
from pathlib import Path

import pytest
from mcap.stream_reader import StreamReader

from ladpipe.errors import LadpipeError
from ladpipe.ingest import inspect_log
from tests.helpers.logs import messages, store, write_bag, write_mcap


def _counts(path: Path) -> tuple[dict[str, int], bool]:
    doc = inspect_log(path)
    return {t["name"]: t["count"] for t in doc["topics"]}, bool(doc["complete"])


def _try(path: Path, data: bytes, tally: Counter[str]) -> tuple[dict[str, int], bool] | None:
    """Write ``data`` to ``path`` and open it: its counts, or None after a clean error (tallied)."""
    path.write_bytes(data)
    tally["cases tried"] += 1
    try:
        return _counts(path)
    except LadpipeError:
        tally["clean errors"] += 1
        return None


def _mcap_records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of each top-level MCAP record (walked here, independently of ladpipe)."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        op, ln = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, pos + 9 + ln))
        pos += 9 + ln
    return out


def _mcap_complete(data: bytes) -> Counter[str]:
    """Per topic, the messages the mcap library streams from a cut log before it stops."""
    seen: Counter[str] = Counter()
    topics: dict[int, str] = {}
    try:
        for rec in StreamReader(_Bytes(data), skip_magic=False).records:
            name = type(rec).__name__
            if name == "Channel":
                topics[rec.id] = rec.topic  # type: ignore[attr-defined]
            elif name == "Message":
                seen[topics[rec.channel_id]] += 1  # type: ignore[attr-defined]
    except Exception:
        pass
    return seen


class _Bytes:
    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    def read(self, n: int) -> bytes:
        out = self.data[self.pos : self.pos + n]
        self.pos += len(out)
        return out


def _cuts(records: list[tuple[int, int, int]], size: int) -> list[int]:
    cuts = {size - 1, size - 8}
    for _op, start, end in records:
        cuts.update((start, start + 1, (start + end) // 2, end - 1))
    return sorted(c for c in cuts if 8 < c < size)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_mcap_cut_everywhere_keeps_every_complete_message(
    tmp_path: Path, compression: str, tally: Counter[str]
) -> None:
    ts = store()
    full = write_mcap(tmp_path / "full.mcap", ts, messages(ts, 40), compression=compression, chunk_size=6 << 10)
    data = full.read_bytes()
    whole, _ = _counts(full)
    cut = tmp_path / "cut.mcap"
    for at in _cuts(_mcap_records(data), len(data)):
        opened = _try(cut, data[:at], tally)
        if opened is None:
            assert at < 200, f"cut at {at}: refused a log that holds complete messages"
            continue
        kept, complete = opened
        floor = _mcap_complete(data[:at])
        lost = sum(max(0, floor[t] - kept.get(t, 0)) for t in floor)
        tally["messages lost"] += lost
        assert lost == 0, f"cut at {at}: kept {kept}, the mcap library streams {dict(floor)}"
        assert all(kept[t] <= whole[t] for t in kept)
        assert not complete or kept == whole


def _bag_records(data: bytes, pos: int = 13) -> list[tuple[dict[str, bytes], int, int, int]]:
    """(header fields, start, data offset, end) of each record (walked here, independently of ladpipe)."""
    out = []
    while pos + 8 <= len(data):
        (hl,) = struct.unpack_from("<I", data, pos)
        if pos + 8 + hl > len(data):
            break
        (dl,) = struct.unpack_from("<I", data, pos + 4 + hl)
        fields, k = {}, pos + 4
        while k < pos + 4 + hl:
            (n,) = struct.unpack_from("<I", data, k)
            key, _, value = data[k + 4 : k + 4 + n].partition(b"=")
            fields[key.decode()] = value
            k += 4 + n
        if pos + 8 + hl + dl > len(data):
            break
        out.append((fields, pos, pos + 8 + hl, pos + 8 + hl + dl))
        pos += 8 + hl + dl
    return out


def test_bag_cut_everywhere_keeps_every_complete_message(tmp_path: Path, tally: Counter[str]) -> None:
    ts = store(ros1=True)
    full = write_bag(tmp_path / "full.bag", ts, messages(ts, 100))
    data = full.read_bytes()
    records = _bag_records(data)
    whole, _ = _counts(full)
    inner = []  # (message end in the file) of every message record inside the (uncompressed) chunks
    for fields, _start, body, end in records:
        if fields["op"] == b"\x05":
            inner += [body + e for f, _s, _b, e in _bag_records(data[body:end], 0) if f["op"] == b"\x02"]
    cut = tmp_path / "cut.bag"
    for at in _cuts([(0, s, e) for _f, s, _b, e in records], len(data)):
        opened = _try(cut, data[:at], tally)
        if opened is None:
            assert at < 4200, f"cut at {at}: refused a log that holds complete messages"
            continue
        kept, complete = opened
        floor = sum(1 for e in inner if e <= at)
        lost = max(0, floor - sum(kept.values()))
        tally["messages lost"] += lost
        assert lost == 0, f"cut at {at}: kept {sum(kept.values())} of the {floor} complete messages"
        assert not complete or kept == whole


@pytest.mark.parametrize("fmt", ["mcap", "bag"])
def test_flipped_header_bytes_never_crash_or_hide_a_loss(tmp_path: Path, fmt: str, tally: Counter[str]) -> None:
    """Every byte of every record's length fields and opcode flipped: a clean error or a count that is
    either the whole log's or marked incomplete, never a traceback and never a silent loss."""
    ros1 = fmt == "bag"
    ts = store(ros1=ros1)
    full = (write_bag if ros1 else write_mcap)(tmp_path / f"full.{fmt}", ts, messages(ts, 40))
    data = full.read_bytes()
    whole, _ = _counts(full)
    if ros1:
        spots = [s + k for _f, s, b, _e in _bag_records(data) for k in (0, 1, 2, 3, b - 4, b - 3, b - 2, b - 1)]
    else:
        spots = [s + k for _op, s, _e in _mcap_records(data) for k in range(9)]
    bad = tmp_path / f"bad.{fmt}"
    for at in sorted(s for s in set(spots) if s < len(data)):
        flipped = bytearray(data)
        flipped[at] ^= 0xFF
        opened = _try(bad, bytes(flipped), tally)
        if opened is None:
            continue
        kept, complete = opened
        silent = complete and sum(kept.values()) < sum(whole.values())
        tally["silent losses"] += silent
        assert not silent, f"byte {at} flipped: {kept} of {whole} with complete=true"
