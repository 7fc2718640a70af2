"""The one rule for topic names: which names a topic may have, and the file-name key ingest writes a topic's
table under and sync finds it by (standard library only, so the protocol checks its topics by it)."""

from __future__ import annotations

__all__ = ["MAX_TOPIC_CHARS", "topic_key", "topic_problem"]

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
