"""Check a manifest against its schema when it is exported, with the same validator the chair runs
(:mod:`ladpipe.runtime.manifest`), so an exporter cannot write what the runtime would refuse."""

from __future__ import annotations

from typing import Any

from ladpipe.errors import FormatError
from ladpipe.runtime.manifest import MANIFEST_SCHEMA, manifest_schema, schema_problems

__all__ = ["MANIFEST_SCHEMA", "validate_manifest"]


def validate_manifest(manifest: dict[str, Any]) -> None:
    """Raise :class:`FormatError` listing every schema violation of ``manifest``."""
    problems = schema_problems(manifest, manifest_schema())
    if problems:
        raise FormatError(
            f"manifest breaks its schema: {'; '.join(problems[:8])}",
            path=MANIFEST_SCHEMA,
            fix="this is a bug in the exporter; report it with the manifest",
        )
