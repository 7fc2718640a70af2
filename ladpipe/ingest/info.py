"""``ladpipe inspect``: what ``rosbag info`` tells about a log, for every log ingest reads, without decoding.

Duration, start and end (log time), size, chunk compression, and per topic its message count, type, first and
last time and rate. The rate is messages per second over the topic's span (the gaps between its messages
averaged: recorders write in bursts, so the median gap that ``rosbag info --freq`` uses reads 1-3 kHz for
50 Hz topics in real bags); a topic with one or two messages has none.
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Any

from ladpipe.ingest.formats import open_log

__all__ = ["MIN_RATE_COUNT", "info_text", "inspect_log"]

MIN_RATE_COUNT = 3  # fewer messages than this: no rate (one gap is no frequency)


def _rate(count: int, first: int | None, last: int | None) -> float | None:
    """Messages per second over a topic's span; None below :data:`MIN_RATE_COUNT` messages."""
    if count < MIN_RATE_COUNT or first is None or last is None or last <= first:
        return None
    return (count - 1) * 1e9 / (last - first)


def inspect_log(path: str | Path) -> dict[str, Any]:
    """Topics, types, counts, first/last log times and rates of a log, its span, size and compression,
    without decoding any message::

        from ladpipe.ingest import inspect_log
        info = inspect_log("data/raw/run.bag")
        print(info["duration_s"], [(t["name"], t["count"], t["rate_hz"]) for t in info["topics"]])
    """
    import numpy as np

    from ladpipe.ingest.types import normalize_type

    source = open_log(Path(path))
    counts: dict[int, int] = {}
    first: dict[int, int] = {}
    last: dict[int, int] = {}
    try:
        for batch in source.batches():
            if not len(batch):
                continue
            ids, inverse = np.unique(batch.conn, return_inverse=True)
            n = np.bincount(inverse)
            lo = np.full(len(ids), np.iinfo(np.int64).max)
            hi = np.full(len(ids), np.iinfo(np.int64).min)
            np.minimum.at(lo, inverse, batch.time)
            np.maximum.at(hi, inverse, batch.time)
            for cid, c, a, b in zip(ids.tolist(), n.tolist(), lo.tolist(), hi.tolist(), strict=True):
                counts[cid] = counts.get(cid, 0) + c
                first[cid] = min(first.get(cid, a), a)
                last[cid] = max(last.get(cid, b), b)
        topics: dict[str, dict[str, Any]] = {}
        for cid, conn in sorted(source.connections.items()):
            t = topics.setdefault(
                conn.topic,
                {
                    "name": conn.topic,
                    "type": normalize_type(conn.msgtype) if conn.msgtype else "",
                    "count": 0,
                    "first_ns": None,
                    "last_ns": None,
                },
            )
            if counts.get(cid):
                t["count"] += counts[cid]
                t["first_ns"] = first[cid] if t["first_ns"] is None else min(t["first_ns"], first[cid])
                t["last_ns"] = last[cid] if t["last_ns"] is None else max(t["last_ns"], last[cid])
        listed = [topics[k] | {"rate_hz": _rate(topics[k]["count"], topics[k]["first_ns"], topics[k]["last_ns"])}
                  for k in sorted(topics)]
        start = min(first.values(), default=None)
        end = max(last.values(), default=None)
        return {
            "path": str(path),
            "format": source.format,
            "complete": source.state.complete,
            "warnings": list(source.state.warnings),
            "size_bytes": source.size,
            "messages": sum(t["count"] for t in listed),
            "start_ns": start,
            "end_ns": end,
            "duration_s": (end - start) / 1e9 if start is not None and end is not None else None,
            "compression": {
                "chunks": dict(sorted(source.state.chunks.items())),
                "file": source.state.file_compression or None,
            },
            "topics": listed,
        }
    finally:
        source.close()


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return f"{n} B"  # pragma: no cover - the loop returns


def _when(ns: int) -> str:
    stamp = dt.datetime.fromtimestamp(ns / 1e9, tz=dt.UTC)
    return f"{stamp:%b %d %Y %H:%M:%S}.{ns % 10**9 // 10**6:03d} UTC ({ns / 1e9:.6f})"


def _compression(info: dict[str, Any]) -> str:
    chunks: dict[str, int] = info["compression"]["chunks"]
    total = sum(chunks.values())
    parts = [f"{name} [{n}/{total} chunks]" for name, n in sorted(chunks.items(), key=lambda kv: -kv[1])]
    if info["compression"]["file"]:
        parts.append(f"{info['compression']['file']} (whole file)")
    return ", ".join(parts) or "none"


def info_text(info: dict[str, Any]) -> str:
    """``inspect_log``'s result laid out as ``rosbag info`` does."""
    lines = [f"path:        {info['path']}", f"format:      {info['format']}"]
    if info["duration_s"] is not None:
        secs = info["duration_s"]
        lines.append(f"duration:    {int(secs // 60)}:{secs % 60:05.2f}s ({secs:.2f}s)")
        lines.append(f"start:       {_when(info['start_ns'])}")
        lines.append(f"end:         {_when(info['end_ns'])}")
    lines += [
        f"size:        {_size(info['size_bytes'])}",
        f"messages:    {info['messages']}",
        f"compression: {_compression(info)}",
    ]
    if not info["complete"]:
        lines.append("complete:    no (cut off or damaged: every complete message counted)")
    width = max((len(t["name"]) for t in info["topics"]), default=0)
    digits = max((len(str(t["count"])) for t in info["topics"]), default=1)
    for i, t in enumerate(info["topics"]):
        rate = f" @ {t['rate_hz']:8.2f} Hz" if t["rate_hz"] is not None else " " * 14
        head = "topics:     " if i == 0 else " " * 12
        lines.append(f"{head} {t['name']:<{width}}  {t['count']:>{digits}} msgs{rate} : {t['type']}")
    return "\n".join(lines)
