"""Names of ingest's output files: light (standard library only), so sync finds them without loading readers."""

from __future__ import annotations

__all__ = ["topic_key"]


def topic_key(topic: str) -> str:
    """The file-name key of a topic (DESIGN.md): no leading ``/``, other ``/`` as ``__``; ``/`` alone is
    ``_root`` (a file named ``.parquet`` would be hidden). Ingest names files by it and sync finds them by it."""
    key = topic.lstrip("/").replace("/", "__")
    return key or "_root"
