"""Validate a manifest against ``schemas/artifact-manifest.schema.json``.

A small validator for the JSON Schema subset the schema uses (type, const, enum, required, properties,
additionalProperties, items, minItems/maxItems, minimum/exclusiveMinimum, pattern, local ``$ref``); it
collects
every problem with its JSON path, so one run shows them all.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from ladpipe.errors import FormatError

__all__ = ["MANIFEST_SCHEMA", "schema_problems", "validate_manifest"]

MANIFEST_SCHEMA = Path(__file__).resolve().parents[2] / "schemas" / "artifact-manifest.schema.json"

_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,),
    "array": (list,),
    "string": (str,),
    "boolean": (bool,),
    "null": (type(None),),
    "integer": (int,),
    "number": (int, float),
}


def _is(value: Any, kind: str) -> bool:
    if kind in ("integer", "number") and isinstance(value, bool):
        return False
    return isinstance(value, _TYPES[kind])


def schema_problems(value: Any, schema: dict[str, Any], root: dict[str, Any], where: str = "$") -> list[str]:
    """Every way ``value`` breaks ``schema`` (``root`` resolves ``#/$defs/...``)."""
    if "$ref" in schema:
        target: Any = root
        for part in str(schema["$ref"]).removeprefix("#/").split("/"):
            target = target[part]
        return schema_problems(value, target, root, where)
    out: list[str] = []
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        if not any(_is(value, k) for k in kinds):
            return [f"{where}: expected {'/'.join(kinds)}, got {type(value).__name__}"]
    if "const" in schema and value != schema["const"]:
        out.append(f"{where}: must be {schema['const']!r}, got {value!r}")
    if "enum" in schema and value not in schema["enum"]:
        out.append(f"{where}: must be one of {schema['enum']}, got {value!r}")
    if isinstance(value, str) and "pattern" in schema and not re.search(schema["pattern"], value):
        out.append(f"{where}: {value!r} does not match {schema['pattern']}")
    if _is(value, "number"):
        if "minimum" in schema and value < schema["minimum"]:
            out.append(f"{where}: {value} < {schema['minimum']}")
        if "exclusiveMinimum" in schema and value <= schema["exclusiveMinimum"]:
            out.append(f"{where}: {value} <= {schema['exclusiveMinimum']}")
    if isinstance(value, list):
        if len(value) < schema.get("minItems", 0) or len(value) > schema.get("maxItems", len(value)):
            out.append(f"{where}: {len(value)} items is outside the allowed count")
        if "items" in schema:
            for i, item in enumerate(value):
                out += schema_problems(item, schema["items"], root, f"{where}[{i}]")
    if isinstance(value, dict):
        out += [f"{where}: missing {key!r}" for key in schema.get("required", []) if key not in value]
        props = schema.get("properties", {})
        extra = schema.get("additionalProperties", True)
        for key, item in value.items():
            if key in props:
                out += schema_problems(item, props[key], root, f"{where}.{key}")
            elif extra is False:
                out.append(f"{where}: unexpected key {key!r}")
            elif isinstance(extra, dict):
                out += schema_problems(item, extra, root, f"{where}.{key}")
    return out


def validate_manifest(manifest: dict[str, Any], schema_path: Path = MANIFEST_SCHEMA) -> None:
    """Raise :class:`FormatError` listing every schema violation of ``manifest``."""
    schema = json.loads(schema_path.read_text(encoding="utf-8"))
    problems = schema_problems(manifest, schema, schema)
    if problems:
        raise FormatError(
            f"manifest breaks its schema: {'; '.join(problems[:8])}",
            path=schema_path,
            fix="this is a bug in the exporter; report it with the manifest",
        )
