"""Reading the ingest stage's output: ``<session>/ingest.json`` and one Parquet file per topic.

This is the adapter between the raw per-topic tables (message fields as nested structs) and the flat
streams the
sampler works on. Columns are field expressions (``twist.angular.z``, ``axes[1] * 0.6``: ``ladpipe.sync.fields``);
a flattened column of a dotted path's name (``twist.angular.z`` or ``twist_angular_z``) is accepted too.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import pyarrow.parquet as pq

from ladpipe.errors import DataError, FormatError
from ladpipe.io import read_json, safe_name
from ladpipe.protocol import Protocol
from ladpipe.runtime.fields import parse
from ladpipe.sync.fields import NotANumberError, compile_expr, field_paths, is_number
from ladpipe.topics import topic_key

__all__ = ["IngestedSession", "find_sessions", "read_fields"]

INGEST_JSON = "ingest.json"


@dataclass(frozen=True)
class IngestedSession:
    """One ingested session folder: its keys (from sessions.yaml) and topic table."""

    name: str
    folder: Path
    keys: dict[str, Any]
    topics: dict[str, dict[str, Any]]
    doc: dict[str, Any]

    @classmethod
    def read(cls, folder: Path) -> IngestedSession:
        path = folder / INGEST_JSON
        doc = read_json(path, fix="rerun `ladpipe ingest` for this session", error=FormatError)
        if not isinstance(doc, dict) or not isinstance(doc.get("topics", {}), dict):
            raise FormatError(
                "ingest summary is not an object with a 'topics' map",
                path=path,
                fix="rerun `ladpipe ingest` for this session",
            )
        keys = dict(doc.get("keys") or {})
        name = safe_name(str(doc.get("session") or keys.get("session") or folder.name), what="session", path=path)
        for key in ("course", "track"):  # they name the report's figures
            if keys.get(key) is not None:
                safe_name(str(keys[key]), what=key, path=path)
        return cls(name=name, folder=folder, keys=keys, topics=dict(doc.get("topics") or {}), doc=doc)

    def has_file(self, topic: str) -> bool:
        """Whether the default file of ``topic`` exists (whether or not ingest.json lists it)."""
        return (self.folder / f"{topic_key(topic)}.parquet").exists()

    def topic_file(self, topic: str, protocol: Protocol) -> Path:
        """The Parquet file of ``topic``; a clear error naming protocol and session when it is not there."""
        entry = self.topics.get(topic)
        if entry is not None and entry.get("file"):
            path = Path(str(entry["file"]))
            path = path if path.is_absolute() else self.folder / path
        else:
            path = self.folder / f"{topic_key(topic)}.parquet"
        if entry is None and not path.exists():
            have = ", ".join(sorted(self.topics)) or "none"
            raise DataError(
                f"protocol {protocol.name!r} needs topic {topic} but session {self.name!r} has no such "
                f"stream (topics: {have})",
                path=self.folder / INGEST_JSON,
                fix=f"record {topic}, or edit 'topics' in {protocol.source or 'the protocol'}",
            )
        if not path.exists():
            raise DataError(
                f"session {self.name!r}: topic {topic} is listed but its file is missing",
                path=path,
                fix="rerun `ladpipe ingest` for this session",
            )
        return path


def find_sessions(root: Path) -> list[IngestedSession]:
    """Every committed session folder under ``root`` (one with an ``ingest.json``), sorted by name.

    Hidden folders (``.<session>.*.tmp``, ``.<session>.*.old``) are an ingest's work in progress or what a
    crashed one left: never sessions.
    """
    if not root.is_dir():
        raise DataError("ingested folder not found", path=root, fix="run `ladpipe ingest ... --out` first")
    committed = [p for p in sorted(root.glob(f"*/{INGEST_JSON}")) if not p.parent.name.startswith(".")]
    sessions = [IngestedSession.read(p.parent) for p in committed]  # hidden: an ingest not swapped in
    if not sessions:
        raise DataError(
            "no ingested sessions (no */ingest.json)", path=root, fix="run `ladpipe ingest` first"
        )
    return sessions


def read_fields(
    path: Path,
    fields: dict[str, tuple[str, ...]],
    *,
    session: str,
    required: tuple[str, ...] = (),
    role: str | None = None,
    protocol: Protocol | None = None,
    text: tuple[str, ...] = ("frame_id",),
) -> pl.DataFrame:
    """Read ``log_time_ns``, ``stamp_ns`` and named columns; each column tries its candidate field expressions
    (``ladpipe.runtime.fields``) in order and takes the first whose fields the table has.

    Columns in ``required`` must resolve; others come back as null columns when absent. A column that does not
    resolve, or that is not a number (all but those in ``text``), is one error naming the protocol, the role and
    the fields the topic has.
    """
    try:
        lazy = pl.scan_parquet(path)
        schema = lazy.collect_schema()
    except (OSError, pl.exceptions.PolarsError) as err:
        raise FormatError(
            f"cannot read topic table: {err}", path=path, fix="rerun `ladpipe ingest` for this session"
        ) from err
    if "log_time_ns" not in schema:
        raise FormatError("topic table lacks 'log_time_ns'", path=path, fix="rerun `ladpipe ingest`")
    exprs: list[pl.Expr] = [pl.col("log_time_ns").cast(pl.Int64)]
    exprs.append(
        pl.col("stamp_ns").cast(pl.Int64)
        if "stamp_ns" in schema
        else pl.lit(None, dtype=pl.Int64).alias("stamp_ns")
    )
    missing: list[str] = []
    wrong: list[str] = []
    for name, candidates in fields.items():
        try:
            expr = next(
                (e for e in (compile_expr(parse(c), schema) for c in candidates) if e is not None), None
            )
        except NotANumberError as err:
            wrong.append(f"{name}: {err}")
            continue
        if expr is None:
            if name in required:
                missing.append(f"{name} ({' or '.join(candidates)})")
            expr = pl.lit(None)
        elif name not in text and not is_number(lazy.select(expr).collect_schema().dtypes()[0]):
            wrong.append(f"{name}: {' or '.join(candidates)} is not a number")
            continue
        exprs.append(expr.alias(name))
    if missing or wrong:
        where = f"role {role!r} of protocol {protocol.source or protocol.name}: " if role and protocol else ""
        what = f"lacks field(s) {', '.join(missing)}" if missing else f"gives {'; '.join(wrong)}"
        raise DataError(
            f"session {session!r}: {where}topic table {what}; the topic has: "
            f"{', '.join(field_paths(schema)) or 'no fields'}",
            path=path,
            fix="map the role's columns to the topic's numeric fields in the protocol, e.g. "
            "user_cmd: {topic: /joy, lin: 'axes[1]', ang: 'axes[0]'}",
        )
    try:
        return lazy.select(exprs).collect()
    except pl.exceptions.PolarsError as err:
        raise FormatError(f"cannot read topic table: {err}", path=path, fix="rerun `ladpipe ingest`") from err


def parquet_rows(path: Path) -> int:
    """Row count from the Parquet footer."""
    return int(pq.ParquetFile(path).metadata.num_rows)
