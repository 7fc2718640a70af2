"""The sessions manifest (``sessions.yaml``): which log is which session, on which course, day and role.

Schema: ``schemas/sessions.schema.json``. Splits are defined over these keys. Extra keys (``track``, ``lap``,
``sim``) are kept as they are. An evaluated trial names its ``condition`` (:data:`CONDITIONS`): Table II
(``ladpipe.trials``) compares the conditions per track.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ladpipe.errors import DataError
from ladpipe.io import NAME_RULE, atomic_path, name_problem
from ladpipe.yamlfile import read_yaml

__all__ = ["CONDITIONS", "ROLES", "Session", "no_demonstrator", "read_sessions", "write_sessions"]

ROLES = ("train", "test", "practice")
#: Who helped in an evaluated trial: nobody, a human (the demonstrator), or the learned policy.
CONDITIONS = ("nohelp", "human", "policy")
REQUIRED = ("id", "log", "course", "day", "driver", "demonstrator", "role")
#: Keys whose values name output folders and files (a session's folder, a course's or track's figure).
NAMES = ("id", "course", "track")


def no_demonstrator(keys: dict[str, Any]) -> bool:
    """Driven without a demonstrator (``demonstrator: none``, ``-`` or YAML null): the session has no target,
    and may lack the demonstrator's streams. A session without the key at all has a demonstrator."""
    return str(keys.get("demonstrator", "")).strip().lower() in ("none", "null", "-")


@dataclass(frozen=True)
class Session:
    """One recorded session. ``log`` is resolved against the manifest's folder."""

    id: str
    log: Path
    course: str
    day: int
    driver: str
    demonstrator: str
    role: str
    track: str | None = None
    lap: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def condition(self) -> str | None:
        """The trial's condition (:data:`CONDITIONS`), ``None`` for a session that is not an evaluated trial."""
        value = self.extra.get("condition")
        return None if value is None else str(value)

    def keys(self) -> dict[str, Any]:
        """The session keys carried into every downstream table."""
        return {
            "session": self.id,
            "course": self.course,
            "day": self.day,
            "driver": self.driver,
            "demonstrator": self.demonstrator,
            "role": self.role,
            "track": self.track,
            "lap": self.lap,
        }

    def to_yaml(self, root: Path) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "id": self.id,
            "log": self.log.relative_to(root).as_posix() if self.log.is_absolute() else self.log.as_posix(),
            "course": self.course,
            "day": self.day,
            "driver": self.driver,
            "demonstrator": self.demonstrator,
            "role": self.role,
        }
        if self.track is not None:
            doc["track"] = self.track
        if self.lap is not None:
            doc["lap"] = self.lap
        doc.update(self.extra)
        return doc


def read_sessions(path: str | Path) -> list[Session]:
    """Read and validate a sessions manifest, collecting every problem before raising once::

        from ladpipe.sessions import read_sessions
        for s in read_sessions("data/raw/sessions.yaml"):
            print(s.id, s.course, s.role, s.log)
    """
    path = Path(path)
    try:
        doc = read_yaml(path, DataError, fix="see README: sessions.yaml")
    except FileNotFoundError as err:
        raise DataError("sessions manifest not found", path=path, fix="check the path") from err
    entries = doc.get("sessions", doc) if isinstance(doc, dict) else doc
    if not isinstance(entries, list) or not entries:
        raise DataError(
            "a sessions manifest must be a non-empty list of sessions",
            path=path,
            fix="see README: sessions.yaml",
        )
    problems: list[str] = []
    sessions: list[Session] = []
    seen: set[str] = set()
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            problems.append(f"entry {i} is not a mapping")
            continue
        missing = [k for k in REQUIRED if k not in entry]
        if missing:
            problems.append(f"entry {i} lacks {missing}")
            continue
        session = _session(entry, path, f"entry {i}", problems)
        if session is None:
            continue
        if session.id in seen:
            problems.append(f"session id {session.id!r} appears twice")
        seen.add(session.id)
        sessions.append(session)
    if problems:
        raise DataError("; ".join(problems), path=path, fix="each session needs " + ", ".join(REQUIRED))
    return sessions


#: The longest session id: it names a folder and files (``<id>.sync.json``) on every file system.
MAX_ID_CHARS = 100


def _session(entry: dict[Any, Any], path: Path, where: str, problems: list[str]) -> Session | None:
    """``entry`` as a :class:`Session`, or None after adding what is wrong with it to ``problems``."""
    found: list[str] = []
    sid = _text(entry["id"], "id", found)
    if sid is not None and (problem := _id_problem(sid)):
        found.append(problem)
    label = f"session {sid!r}" if sid is not None and len(sid) <= MAX_ID_CHARS else where
    log = _text(entry["log"], "log", found)
    if log is not None and "\x00" in log:
        found.append("'log' holds a NUL character")
    course, driver = _text(entry["course"], "course", found), _text(entry["driver"], "driver", found)
    demonstrator = "none" if entry["demonstrator"] is None else _text(entry["demonstrator"], "demonstrator", found)
    day = _whole(entry["day"], "day", found)
    role = entry["role"]
    if not isinstance(role, str) or role not in ROLES:
        found.append(f"role {role!r} not in {list(ROLES)}")
    track = None if entry.get("track") is None else _text(entry["track"], "track", found)
    condition = entry.get("condition")
    if condition is not None and condition not in CONDITIONS:
        found.append(f"condition {condition!r} not in {list(CONDITIONS)}")
    for key, value in zip(NAMES, (sid, course, track), strict=True):
        problem = None if value is None else name_problem(value)
        if problem is not None:
            found.append(f"{key} {value!r} {problem}: it names output files, so use {NAME_RULE}")
    lap = None if entry.get("lap") is None else _whole(entry["lap"], "lap", found)
    extra: dict[str, Any] = {}
    for key, value in entry.items():
        if key in (*REQUIRED, "track", "lap"):
            continue
        if not isinstance(key, str):
            found.append(f"key {key!r} is not a name")
        elif (problem := _plain(value)) is not None:
            found.append(f"'{key}' {problem}")
        else:
            extra[key] = value
    if found or sid is None or log is None or course is None or driver is None or demonstrator is None or day is None:
        problems.extend(f"{label}: {p}" for p in found)  # each None above added its problem
        return None
    return Session(id=sid, log=path.parent / log, course=course, day=day, driver=driver,
                   demonstrator=demonstrator, role=str(role), track=track, lap=lap, extra=extra)


def _text(value: Any, key: str, found: list[str]) -> str | None:
    """A name-like value (a string, or a whole number written bare) as a string."""
    if isinstance(value, str) and value:
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    found.append(f"'{key}' must be a name (text), got {_shown(value)}")
    return None


def _whole(value: Any, key: str, found: list[str]) -> int | None:
    """A whole number that fits every table's integer column (a digit string counts)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) < 2**31:
        return value
    if isinstance(value, str) and value.strip().isdigit() and len(value.strip()) < 10:
        return int(value)
    found.append(f"'{key}' must be a whole number below 2**31, got {_shown(value)}")
    return None


def _id_problem(sid: str) -> str | None:
    """Why ``sid`` cannot name a folder of its own (too long, a path, hidden, a control character), or None."""
    if len(sid) > MAX_ID_CHARS:
        return f"'id' is {len(sid)} characters, more than {MAX_ID_CHARS}: {sid[:40]!r}..."
    if any(c in sid for c in "/\\") or sid in (".", "..") or sid.startswith(".") or not sid.isprintable():
        return f"'id' {sid!r} must be one plain file name (no '/', '\\', leading '.' or control characters)"
    return None


def _plain(value: Any) -> str | None:
    """Why ``value`` is not plain JSON data (text, finite numbers, booleans, null, lists, mappings), or None:
    extra keys travel into JSON files and tables, where dates, bytes, NaN and huge numbers have no place."""
    if value is None or isinstance(value, str | bool):
        return None
    if isinstance(value, int):
        return None if abs(value) < 2**63 else f"is a whole number too large for any table ({_shown(value)})"
    if isinstance(value, float):
        return None if math.isfinite(value) else f"is {value} (only finite numbers are kept)"
    if isinstance(value, list | dict):
        if isinstance(value, dict) and any(not isinstance(k, str) for k in value):
            return "has a key that is not text"
        items = value.values() if isinstance(value, dict) else value
        return next((p for v in items if (p := _plain(v)) is not None), None)
    return f"is a {type(value).__name__} ({_shown(value)}): quote it to keep it as text"


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def write_sessions(path: Path, sessions: list[Session]) -> None:
    """Write a sessions manifest atomically, logs relative to its folder."""
    root = path.parent.resolve()
    docs = [s.to_yaml(root) for s in sessions]
    with atomic_path(path) as tmp:
        tmp.write_text(yaml.safe_dump({"sessions": docs}, sort_keys=False), encoding="utf-8")
