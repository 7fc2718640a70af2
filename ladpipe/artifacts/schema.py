"""Validate a manifest against ``schemas/artifact-manifest.schema.json`` with jsonschema (draft 2020-12),
collecting every problem with its JSON path so one run shows them all."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ladpipe.errors import FormatError

__all__ = ["MANIFEST_SCHEMA", "schema_problems", "validate_manifest"]

MANIFEST_SCHEMA = Path(__file__).resolve().parents[2] / "schemas" / "artifact-manifest.schema.json"


def schema_problems(value: Any, schema: dict[str, Any]) -> list[str]:
    """Every way ``value`` breaks ``schema``, as ``$.path: message`` lines in a stable order."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(value), key=lambda e: (list(map(str, e.absolute_path)), e.message))
    return [f"{e.json_path}: {e.message}" for e in errors]


def validate_manifest(manifest: dict[str, Any], schema_path: Path = MANIFEST_SCHEMA) -> None:
    """Raise :class:`FormatError` listing every schema violation of ``manifest``."""
    schema = json.loads(schema_path.read_text(encoding="utf-8"))
    problems = schema_problems(manifest, schema)
    if problems:
        raise FormatError(
            f"manifest breaks its schema: {'; '.join(problems[:8])}",
            path=schema_path,
            fix="this is a bug in the exporter; report it with the manifest",
        )
