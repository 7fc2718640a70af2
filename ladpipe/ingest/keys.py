"""Names of ingest's output files, and what their footers tell: light (standard library only until a footer is
read), so sync and replay use them without loading readers."""

from __future__ import annotations

from pathlib import Path

__all__ = ["MAX_TOPIC_CHARS", "items_per_row", "topic_key", "topic_problem"]

#: The longest topic name: its key names a file (``<key>.parquet``, ``<key>.sync.json``) on every file system.
MAX_TOPIC_CHARS = 200


def topic_key(topic: str) -> str:
    """The file-name key of a topic (DESIGN.md): no leading ``/``, other ``/`` as ``__``; ``/`` alone is
    ``_root`` (a file named ``.parquet`` would be hidden). Ingest names files by it and sync finds them by it."""
    key = topic.lstrip("/").replace("/", "__")
    return key or "_root"


def topic_problem(topic: object) -> str | None:
    """Why ``topic`` cannot be a topic that names a file (not text, empty, too long, a control character such as
    NUL), or None."""
    if not isinstance(topic, str) or not topic:
        return f"a topic must be a name, got {topic!r}"
    if len(topic) > MAX_TOPIC_CHARS or not topic.isprintable():
        shown = repr(topic[:40] + "..." if len(topic) > 40 else topic)
        return f"topic {shown} ({len(topic)} characters) must be at most {MAX_TOPIC_CHARS} printable characters"
    return None


def items_per_row(path: Path, field: str) -> float:
    """The most items the list field ``field`` holds per row of the Parquet file ``path``, on average over each
    of its row groups (0 where there is no such field): read from the footer, before any row is, so a file of
    huge lists can be refused before they are loaded."""
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(path).metadata
    names = [meta.schema.column(i).path.split(".")[0] for i in range(meta.num_columns)]
    if field not in names:
        return 0.0
    i = names.index(field)
    groups = (meta.row_group(g) for g in range(meta.num_row_groups))
    return max((rg.column(i).num_values / rg.num_rows for rg in groups if rg.num_rows), default=0.0)
