"""Message types: definitions from the log, the standard typestores, and a lab's ``--msg-dir`` files.

Every type name is normalised to ``pkg/msg/Type``. A type with no definition anywhere is a
:class:`~ladpipe.errors.FormatError` that names the type and the ``--msg-dir`` fix.
"""

from __future__ import annotations

import re
from pathlib import Path, PurePosixPath

from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.base import TypesysError
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

from ladpipe.errors import FormatError, UsageError
from ladpipe.ingest.model import Connection

__all__ = ["TypeRegistry", "normalize_type"]

Typesdict = dict[str, tuple[list[tuple[str, str, object]], list[tuple[str, tuple[int, object]]]]]
_SEP = re.compile(r"^=+\s*$", re.MULTILINE)


def normalize_type(name: str) -> str:
    """``pkg/Type`` and ``pkg/msg/Type`` both become ``pkg/msg/Type``; ``pkg/srv/X_Event`` stays."""
    path = PurePosixPath(name.strip())
    if path.parent.name in ("msg", "srv", "action"):
        return str(path)
    return str(path.parent / "msg" / path.name)


SERVICE_EVENT_INFO = (
    "uint8 event_type\nbuiltin_interfaces/Time stamp\nuint8[16] client_gid\nint64 sequence_number\n"
)


def _srv_types(name: str, text: str) -> tuple[str, Typesdict]:
    """A service-event type (``pkg/srv/X_Event``) from ``.srv`` text: request ``---`` response.

    rosbag2 stores only the service's text as the schema; the event wraps it as ``info`` (ServiceEventInfo)
    plus ``request[<=1]`` and ``response[<=1]``. Returns the rosbags name of the event type and its types.
    """
    base = name.removesuffix("_Event")
    body = _SEP.split(text)[0]
    lines = [ln for ln in body.splitlines() if not ln.startswith("MSG: ")]
    cut = next((i for i, ln in enumerate(lines) if ln.strip() == "---"), len(lines))
    request, response = "\n".join(lines[:cut]) + "\n", "\n".join(lines[cut + 1 :]) + "\n"
    typs: Typesdict = {}
    typs.update(get_types_from_msg(SERVICE_EVENT_INFO, "service_msgs/msg/ServiceEventInfo"))  # type: ignore[arg-type]
    typs.update(get_types_from_msg(request, f"{base}_Request"))  # type: ignore[arg-type]
    typs.update(get_types_from_msg(response, f"{base}_Response"))  # type: ignore[arg-type]
    event = (
        f"service_msgs/ServiceEventInfo info\n{base}_Request[<=1] request\n{base}_Response[<=1] response\n"
    )
    typs.update(get_types_from_msg(event, name))  # type: ignore[arg-type]
    return normalize_msgtype(name), typs


def _parse_msgdef(conn: Connection) -> Typesdict:
    """Parse a connection's embedded definition into a rosbags typesdict."""
    name = normalize_type(conn.msgtype)
    text = conn.msgdef
    if conn.msgdef_format == "idl":
        if text.startswith("=" * 80 + "\nIDL: ") or text.startswith("IDL: "):
            typs: Typesdict = {}
            for section in _SEP.split(text):
                part = section.strip()
                if part.startswith("IDL: "):
                    part = part.split("\n", 1)[1] if "\n" in part else ""
                if part:
                    typs.update(get_types_from_idl(part))  # type: ignore[arg-type]
            return typs
        return get_types_from_idl(text)  # type: ignore[return-value]
    return get_types_from_msg(text, name)  # type: ignore[return-value]


def _load_msg_dirs(dirs: list[Path]) -> Typesdict:
    """Every ``pkg/msg/Name.msg`` under the folders (a folder may itself be ``pkg`` or ``pkg/msg``)."""
    typs: Typesdict = {}
    for root in dirs:
        if not root.is_dir():
            raise UsageError(
                "--msg-dir is not a folder", path=root, fix="pass a folder holding pkg/msg/*.msg"
            )
        for file in sorted(root.rglob("*.msg")):
            pkg = file.parent.parent.name if file.parent.name == "msg" else file.parent.name
            try:
                typs.update(
                    get_types_from_msg(
                        file.read_text(encoding="utf-8"),  # type: ignore[arg-type]
                        f"{pkg}/msg/{file.stem}",
                    )
                )
            except (OSError, UnicodeDecodeError, TypesysError) as err:
                raise UsageError(
                    f"cannot parse message definition: {err}", path=file, fix="check the .msg syntax"
                ) from err
    return typs


def _refs(fields: list[tuple[str, tuple[int, object]]]) -> list[str]:
    """Names of the message types a field list refers to."""
    out: list[str] = []
    for _, (node, detail) in fields:
        if node == Nodetype.NAME:
            out.append(str(detail))
        elif node in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            sub = detail[0]  # type: ignore[index]
            if sub[0] == Nodetype.NAME:
                out.append(str(sub[1]))
    return out


class TypeRegistry:
    """Builds one rosbags typestore per log from its connections, then resolves and validates types."""

    def __init__(self, msg_dirs: list[Path], *, ros1: bool) -> None:
        self._user = _load_msg_dirs(msg_dirs)
        self._ros1 = ros1
        self._default_store: Typestore | None = None
        self._typs: Typesdict = {}
        self.store: Typestore = get_typestore(Stores.EMPTY)
        self._registered: set[str] = set(self.store.fielddefs)

    @property
    def _default(self) -> Typestore:
        """The standard typestore (Noetic or Humble), loaded only when a log lacks a definition."""
        if self._default_store is None:
            self._default_store = get_typestore(Stores.ROS1_NOETIC if self._ros1 else Stores.ROS2_HUMBLE)
        return self._default_store

    def add(self, conn: Connection, *, path: str) -> str:
        """Make ``conn``'s type and everything it refers to known; return the normalised type name."""
        name = normalize_type(conn.msgtype)
        if "/srv/" in name or "/action/" in name:
            name = normalize_msgtype(name)  # rosbags' spelling: pkg/srv/msg/X_Event
        if name in self.store.fielddefs:
            return name
        new: Typesdict = {}
        if conn.msgdef.strip() and conn.msgdef_format != "none":
            try:
                if conn.msgdef_format == "srv":
                    name, new = _srv_types(normalize_type(conn.msgtype), conn.msgdef)
                else:
                    new = _parse_msgdef(conn)
            except (TypesysError, ValueError, IndexError, KeyError) as err:
                raise FormatError(
                    f"topic {conn.topic}: cannot parse the definition of {conn.msgtype}: "
                    f"{str(err).splitlines()[0][:120]}",
                    path=path,
                    fix="pass the type's .msg files with --msg-dir",
                ) from err
        for key, value in new.items():
            self._typs.setdefault(key, value)
        self._close(name, path=path, topic=conn.topic)
        return name

    def _close(self, name: str, *, path: str, topic: str) -> None:
        """Pull in the definitions ``name`` needs (log, then --msg-dir, then the standard store), register."""
        todo, need = [name], {}
        while todo:
            typ = todo.pop()
            if typ in need or typ in self._registered:
                continue
            fdef = self._typs.get(typ) or self._user.get(typ)
            if fdef is None:
                fdef = self._default.fielddefs.get(typ)  # type: ignore[assignment]
            if fdef is None:
                raise FormatError(
                    f"topic {topic}: no definition for message type {typ}",
                    path=path,
                    fix="pass the folder with its .msg files as --msg-dir (pkg/msg/Name.msg)",
                )
            need[typ] = fdef
            todo.extend(_refs(fdef[1]))
        if need:
            try:
                self.store.register(need)  # type: ignore[arg-type]
            except TypesysError as err:
                raise FormatError(
                    f"topic {topic}: conflicting definitions of {name}: {err}",
                    path=path,
                    fix="record the log with one version of each message type",
                ) from err
            self._registered.update(need)

    def definition(self, name: str) -> str:
        """The full ``.msg`` text of a registered type (with its dependencies), for Parquet metadata."""
        try:
            return str(self.store.generate_msgdef(name)[0])
        except (KeyError, TypesysError, ValueError):
            return ""
