"""Provenance: each log with its hash, the protocol, code revision, ladpipe version, artifact and dataset hashes,
and every parameter of ``params.yaml`` by its dotted key."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ladpipe import __version__
from ladpipe.params import load_params
from ladpipe.report.document import Document, Heading, Table
from ladpipe.report.inputs import ReportInputs, read_output

__all__ = ["provenance_section"]


def _flat_params(params: Mapping[str, Any], prefix: str = "") -> list[list[str]]:
    """``params.yaml`` as (dotted key, value) rows, the way ``dvc exp run -S key=value`` names them."""
    rows = []
    for key, value in params.items():
        if isinstance(value, Mapping) and value:
            rows += _flat_params(value, f"{prefix}{key}.")
        else:
            rows.append([f"`{prefix}{key}`", json.dumps(value)])
    return rows


def _git_revision() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance_section(doc: Document, inputs: ReportInputs, info: dict[str, Any], summary: dict[str, Any]) -> None:
    """The logs (each ``ingest.json``), the facts that pin the run (``info`` is the dataset's ``info.json``) and
    the parameters; the code revision and artifact version go into ``summary``."""
    doc.add(Heading("Provenance"))
    rows = []
    if inputs.ingested.is_dir():
        for ij in sorted(inputs.ingested.glob("*/ingest.json")):
            info = read_output(ij) or {}
            src = info.get("source") or {}
            rows.append(
                [
                    str(info.get("session", ij.parent.name)),
                    Path(str(src.get("path", "?"))).name,
                    str(src.get("format", "?")),
                    str(src.get("sha256", "?"))[:16],
                    "yes" if info.get("complete", True) else "**no**",
                ]
            )
    if rows:
        doc.add(Table(["session", "log", "format", "sha256 (first 16)", "complete"], rows, caption="Logs"))
    manifest = read_output(inputs.artifact / "manifest.json") or {}
    dataset_hash = info.get("dataset_hash")
    params = load_params(inputs.params).doc
    revision = _git_revision()
    facts = [
        ["protocol", str(params.get("protocol", "?"))],
        ["code revision", revision],
        ["ladpipe version", __version__],
        ["artifact", f"{manifest.get('name', '–')} {manifest.get('version', '')}".strip()],
        ["artifact content hash", str(manifest.get("content_hash", "–"))],
        ["dataset hash", str((manifest.get("dataset") or {}).get("hash") or dataset_hash or "–")],
    ]
    doc.add(Table(["what", "value"], facts))
    doc.add(Table(["parameter", "value"], _flat_params(params), caption="Parameters (params.yaml)"))
    summary.update({"code_revision": revision, "artifact_version": manifest.get("version")})

