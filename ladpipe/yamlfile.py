"""The one YAML reader of ladpipe's own inputs (sessions manifests, protocols, params, a bag's metadata): bounded.

A YAML file is data a user hands in, so reading it must cost in proportion to its size: the file is refused
above :data:`MAX_BYTES`, a document whose aliases would expand it past :data:`MAX_NODES` values (a "billion
laughs") or that nests deeper than :data:`MAX_DEPTH` is refused while it is composed, before it is built.
Every refusal, like bad UTF-8 or bad syntax, is one :class:`~ladpipe.errors.LadpipeError` of the caller's kind.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from ladpipe.errors import LadpipeError

__all__ = ["MAX_BYTES", "MAX_DEPTH", "MAX_NODES", "read_yaml"]

#: The largest YAML file read (a lab's manifest of thousands of sessions is well under it).
MAX_BYTES = 2 << 20
#: The most values (scalars, lists, mappings) a document may hold once its aliases are expanded.
MAX_NODES = 200_000
#: The deepest nesting of lists and mappings.
MAX_DEPTH = 64


class _Refused(yaml.YAMLError):
    """A document over one of the bounds (raised inside the composer, turned into the caller's error)."""


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader that counts, while composing, how many values each node stands for with its
    aliases expanded, and how deep it is; an alias costs what its anchor holds, every time it is used."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._weight: dict[int, int] = {}
        self._depth = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:  # type: ignore[override]
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise _Refused(f"nested deeper than {MAX_DEPTH} levels")
            node = super().compose_node(parent, index)  # type: ignore[misc]
        finally:
            self._depth -= 1
        if node is None:
            return None
        weight = 1
        if isinstance(node, yaml.SequenceNode):
            weight += sum(self._weight.get(id(child), 1) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            weight += sum(self._weight.get(id(k), 1) + self._weight.get(id(v), 1) for k, v in node.value)
        if weight > MAX_NODES:
            raise _Refused(f"its aliases expand it past {MAX_NODES} values")
        self._weight[id(node)] = weight
        return node


def read_yaml(path: Path, error: type[LadpipeError], *, fix: str) -> Any:
    """The document in ``path``, or ``error`` (one line naming ``path``, ending in ``fix``) where the file is
    too large, not UTF-8, not YAML or over a bound. A missing file raises :class:`FileNotFoundError`, for the
    caller to name what it looked for."""
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise error(f"is {size} bytes, more than the {MAX_BYTES} a YAML input may have", path=path, fix=fix)
        data = path.read_bytes()
    except FileNotFoundError:
        raise
    except OSError as err:
        raise error(f"cannot read: {err.strerror or err}", path=path, fix="check the path") from err
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"is not UTF-8 text (byte {err.start})", path=path, fix=f"save it as UTF-8; {fix}") from err
    loader = _BoundedLoader(text)
    try:
        return loader.get_single_data()
    except _Refused as err:
        raise error(f"refused: {err}", path=path, fix=fix) from err
    except yaml.YAMLError as err:
        raise error(f"does not parse as YAML: {' '.join(str(err).split())}", path=path, fix=fix) from err
    finally:
        loader.dispose()
