"""The sessions manifest (``sessions.yaml``): which log is which session, on which course, day and role.

Schema: ``schemas/sessions.schema.json``. Splits are defined over these keys. Extra keys (``track``, ``lap``,
``sim``) are kept as they are. An evaluated trial names its ``condition`` (:data:`CONDITIONS`): Table II
(``ladpipe.trials``) compares the conditions per track.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ladpipe.errors import DataError
from ladpipe.io import NAME_RULE, atomic_path, name_problem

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
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as err:
        raise DataError(
            f"cannot read sessions manifest: {str(err).splitlines()[0]}",
            path=path,
            fix="check the path and YAML syntax",
        ) from err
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
        if entry["role"] not in ROLES:
            problems.append(f"session {entry['id']!r}: role {entry['role']!r} not in {list(ROLES)}")
        if entry.get("condition") is not None and entry["condition"] not in CONDITIONS:
            problems.append(
                f"session {entry['id']!r}: condition {entry['condition']!r} not in {list(CONDITIONS)}"
            )
        for key in NAMES:
            value = str(entry.get(key))
            problem = None if entry.get(key) is None and key != "id" else name_problem(value)
            if problem is not None:
                problems.append(f"entry {i}: {key} {value!r} {problem}: it names output files, so use {NAME_RULE}")
        if entry["id"] in seen:
            problems.append(f"session id {entry['id']!r} appears twice")
        seen.add(str(entry["id"]))
        extra = {k: v for k, v in entry.items() if k not in (*REQUIRED, "track", "lap")}
        sessions.append(
            Session(
                id=str(entry["id"]),
                log=(path.parent / str(entry["log"])),
                course=str(entry["course"]),
                day=int(entry["day"]),
                driver=str(entry["driver"]),
                demonstrator=str(entry["demonstrator"]),
                role=str(entry["role"]),
                track=None if entry.get("track") is None else str(entry["track"]),
                lap=None if entry.get("lap") is None else int(entry["lap"]),
                extra=extra,
            )
        )
    if problems:
        raise DataError("; ".join(problems), path=path, fix="each session needs " + ", ".join(REQUIRED))
    return sessions


def write_sessions(path: Path, sessions: list[Session]) -> None:
    """Write a sessions manifest atomically, logs relative to its folder."""
    root = path.parent.resolve()
    docs = [s.to_yaml(root) for s in sessions]
    with atomic_path(path) as tmp:
        tmp.write_text(yaml.safe_dump({"sessions": docs}, sort_keys=False), encoding="utf-8")
