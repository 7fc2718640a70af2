"""The manifest's JSON Schema, checked on the chair with the standard library only (no jsonschema there).

The schema is ``manifest.schema.json`` beside this module (``schemas/artifact-manifest.schema.json`` in the
repository links to it). :func:`schema_problems` implements the draft 2020-12 keywords that schema uses
(``type``, ``const``, ``enum``, ``required``, ``properties``, ``additionalProperties``, ``items``,
``minItems``, ``maxItems``, ``minimum``, ``maximum``, ``exclusiveMinimum``, ``pattern``, local ``$ref``) and refuses a
schema that uses any other, so a keyword added to the schema is never silently ignored here.
"""

from __future__ import annotations

import functools
import json
import math
import re
from pathlib import Path
from typing import Any

__all__ = ["MANIFEST_SCHEMA", "manifest_schema", "schema_problems"]

MANIFEST_SCHEMA = Path(__file__).with_name("manifest.schema.json")
_ANNOTATIONS = {"$schema", "$id", "$defs", "title", "description", "version"}
_KEYWORDS = {
    "type",
    "const",
    "enum",
    "required",
    "properties",
    "additionalProperties",
    "items",
    "minItems",
    "maxItems",
    "minimum",
    "maximum",
    "exclusiveMinimum",
    "pattern",
    "$ref",
}
_TYPES: dict[str, Any] = {
    "object": lambda v: isinstance(v, dict),
    "array": lambda v: isinstance(v, list),
    "string": lambda v: isinstance(v, str),
    "boolean": lambda v: isinstance(v, bool),
    "null": lambda v: v is None,
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v),
}
MAX_PROBLEMS = 20


@functools.cache
def manifest_schema() -> dict[str, Any]:
    """The manifest schema (read once)."""
    schema: dict[str, Any] = json.loads(MANIFEST_SCHEMA.read_text(encoding="utf-8"))
    return schema


def schema_problems(value: Any, schema: dict[str, Any]) -> list[str]:
    """Every way ``value`` breaks ``schema`` (at most :data:`MAX_PROBLEMS`), as ``$.path: message``."""
    problems: list[str] = []
    _check(value, schema, schema, "$", problems)
    return problems[:MAX_PROBLEMS]


def _check(value: Any, node: dict[str, Any], root: dict[str, Any], at: str, out: list[str]) -> None:
    unknown = set(node) - _KEYWORDS - _ANNOTATIONS
    if unknown:
        raise ValueError(f"schema keyword(s) {sorted(unknown)} at {at} are not implemented")
    if len(out) >= MAX_PROBLEMS:
        return
    if "$ref" in node:
        ref = str(node["$ref"])
        if not ref.startswith("#/$defs/"):
            raise ValueError(f"only local $defs references are implemented, not {ref!r}")
        _check(value, root["$defs"][ref[len("#/$defs/") :]], root, at, out)
    if "type" in node:
        types = node["type"] if isinstance(node["type"], list) else [node["type"]]
        if not any(_TYPES[t](value) for t in types):
            out.append(f"{at}: {_show(value)} is not of type {' or '.join(types)}")
            return
    if "const" in node and not _same(value, node["const"]):
        out.append(f"{at}: {_show(value)} must be {node['const']!r}")
    if "enum" in node and not any(_same(value, e) for e in node["enum"]):
        out.append(f"{at}: {_show(value)} is not one of {node['enum']!r}")
    if isinstance(value, dict):
        for key in node.get("required", []):
            if key not in value:
                out.append(f"{at}: {key!r} is required")
        props = node.get("properties", {})
        extra = node.get("additionalProperties", True)
        for key, item in value.items():
            if key in props:
                _check(item, props[key], root, f"{at}.{key}", out)
            elif extra is False:
                out.append(f"{at}: unexpected field {key!r}")
            elif isinstance(extra, dict):
                _check(item, extra, root, f"{at}.{key}", out)
    if isinstance(value, list):
        if len(value) < node.get("minItems", 0):
            out.append(f"{at}: needs at least {node['minItems']} items, has {len(value)}")
        if "maxItems" in node and len(value) > node["maxItems"]:
            out.append(f"{at}: allows at most {node['maxItems']} items, has {len(value)}")
        if "items" in node:
            for i, item in enumerate(value):
                _check(item, node["items"], root, f"{at}[{i}]", out)
    if _TYPES["number"](value):
        if "minimum" in node and value < node["minimum"]:
            out.append(f"{at}: {value!r} is less than {node['minimum']!r}")
        if "maximum" in node and value > node["maximum"]:
            out.append(f"{at}: {value!r} is more than {node['maximum']!r}")
        if "exclusiveMinimum" in node and value <= node["exclusiveMinimum"]:
            out.append(f"{at}: {value!r} must be more than {node['exclusiveMinimum']!r}")
    if isinstance(value, str) and "pattern" in node and re.search(node["pattern"], value) is None:
        out.append(f"{at}: {_show(value)} does not match {node['pattern']!r}")


def _same(a: Any, b: Any) -> bool:
    """JSON equality: ``1`` is not ``True``."""
    return bool((type(a) is type(b) and a == b) or (_TYPES["number"](a) and _TYPES["number"](b) and a == b))


def _show(value: Any) -> str:
    text = json.dumps(value, allow_nan=True, default=str)
    return text if len(text) <= 40 else text[:37] + "..."
