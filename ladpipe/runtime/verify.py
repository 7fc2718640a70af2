"""Verify an artifact folder before anything in it is parsed.

Checks, in order: the manifest is a small regular file; its signature (when a public key is given) over the
raw bytes; it is strict JSON (no NaN, no repeated key, not nested deeper than :data:`MAX_DEPTH`); the format
name and version; every listed path stays inside the folder and is an allowed data file; every field against
the manifest schema (:mod:`ladpipe.runtime.manifest`); no unlisted file or link is present (but the output
marker, :data:`ladpipe.io.MARKER`, whose bytes are fixed); every file's size and sha256; the content hash (every
field but the hash itself). Only then may arrays be loaded, and only from the bytes that were checked
(:class:`VerifiedArtifact`): each file is read once, so a file swapped after its check cannot be what is parsed.
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from ladpipe.errors import VerificationError
from ladpipe.io import MARKER, is_marker
from ladpipe.runtime.format import (
    ALLOWED_SUFFIXES,
    FORMAT_NAME,
    MANIFEST,
    MAX_MANIFEST_BYTES,
    SIGNATURE,
    SUPPORTED_VERSIONS,
    content_hash,
    read_regular,
    sha256_bytes,
)
from ladpipe.runtime.manifest import manifest_schema, schema_problems
from ladpipe.runtime.signature import (
    TRUST_ENV,
    PublicKey,
    load_public_key,
    trust_store,
    trusted_keys,
    verify_signature,
)

__all__ = ["VerifiedArtifact", "read_artifact", "signature_keys", "verify_artifact"]

_FIX = "fetch the artifact again (dvc artifacts get / dvc pull) or re-export it with `ladpipe train`"


@dataclass(frozen=True)
class VerifiedArtifact:
    """A verified artifact in memory: its manifest, the bytes of every file it lists (the very bytes that were
    hashed: parse these, never the folder again, which may have changed since) and the trusted key whose
    signature held (``None`` where an unsigned artifact was allowed)."""

    manifest: dict[str, Any]
    files: dict[str, bytes]
    signed_by: Path | None


def verify_artifact(
    artifact_dir: str | Path,
    public_key: str | Path | None = None,
    *,
    trust: str | Path | None = None,
    allow_unsigned: bool = False,
) -> dict[str, Any]:
    """Verify ``artifact_dir`` and return its manifest; raise :class:`VerificationError` on any problem.

    The manifest must be signed by ``public_key`` or by a key of the trust store (``trust``, else the folder
    or key that ``LADPIPE_TRUSTED_KEYS`` names); without one, verification fails. ``allow_unsigned`` is the
    explicit way out for the lab's own tests and the simulator's closed loop: it lets an artifact without a
    signature through, but never switches a configured key off: a signed artifact must still be signed by
    ``public_key`` or a trusted key, and an unsigned one loaded where trusted keys are configured says so on
    stderr::

        from ladpipe.runtime import verify_artifact
        manifest = verify_artifact("models/assist-policy", public_key="keys/lab.pem.pub")
        print(manifest["name"], manifest["version"], manifest["content_hash"])
    """
    keys = signature_keys(artifact_dir, public_key, trust=trust, allow_unsigned=allow_unsigned)
    return read_artifact(artifact_dir, keys).manifest


def read_artifact(artifact_dir: str | Path, keys: Sequence[PublicKey] = ()) -> VerifiedArtifact:
    """Verify ``artifact_dir`` (its signature under one of ``keys``, when any are given; see
    :func:`signature_keys` for the chair's choice of keys) and return it in memory, every file read once."""
    root = Path(artifact_dir)
    manifest_path = root / MANIFEST
    raw = _read_manifest_bytes(root, manifest_path)
    signed_by = verify_signature(raw, root / SIGNATURE, list(keys)).path if keys else None
    manifest = _parse(raw, manifest_path)
    _check_format(manifest, manifest_path)
    listed = _check_listing(manifest, manifest_path)  # the paths first: their refusals name the danger
    _check_schema(manifest, manifest_path)
    problems = _unlisted(root, listed)
    files, file_problems = _read_files(root, manifest["files"])
    problems += file_problems
    if not problems and manifest.get("content_hash") != content_hash(manifest):
        problems.append(f"content hash {manifest.get('content_hash')} does not match the manifest's content")
    if problems:
        more = f" (+{len(problems) - 1} more)" if len(problems) > 1 else ""
        raise VerificationError(f"{problems[0]}{more}", path=root, fix=_FIX)
    return VerifiedArtifact(manifest, files, signed_by)


def signature_keys(
    artifact_dir: str | Path,
    public_key: str | Path | None = None,
    *,
    trust: str | Path | None = None,
    allow_unsigned: bool = False,
) -> list[PublicKey]:
    """The keys ``artifact_dir``'s signature must hold under: ``public_key``, else the trust store's; ``[]``
    where an unsigned artifact is allowed through.

    A configured key is never switched off by ``allow_unsigned``: a signed artifact is checked against it, and
    an unsigned one loaded where a trust store is configured is announced on stderr (one warning line).
    """
    root = Path(artifact_dir)
    if public_key is not None:
        return [load_public_key(Path(public_key), follow=True)]
    keys = trusted_keys(trust)
    if not keys and not allow_unsigned:
        raise VerificationError(
            "no trusted key to check the artifact's signature with",
            path=root,
            fix=f"pass --trust (or set {TRUST_ENV}) to the lab's public keys; --allow-unsigned is for lab tests",
        )
    signature = root / SIGNATURE
    if keys and allow_unsigned and not (signature.exists() or signature.is_symlink()):
        print(f"warning: {root}: not signed, loaded anyway (--allow-unsigned) although the trust store "
              f"{trust_store(trust)} is configured", file=sys.stderr)
        return []
    return keys


def _read_manifest_bytes(root: Path, manifest_path: Path) -> bytes:
    if not root.is_dir():
        raise VerificationError(
            "not an artifact folder", path=root, fix="pass the folder holding manifest.json"
        )
    try:
        return read_regular(manifest_path, MAX_MANIFEST_BYTES)
    except OSError as err:
        raise VerificationError(
            "manifest.json is missing or not a regular file", path=manifest_path, fix=_FIX
        ) from err
    except ValueError as err:
        raise VerificationError(f"manifest.json is {err}", path=manifest_path, fix=_FIX) from err


def _parse(raw: bytes, manifest_path: Path) -> dict[str, Any]:
    """The manifest as JSON: strict (no NaN or Infinity, no repeated key) and at most :data:`MAX_DEPTH` deep."""
    try:
        text = raw.decode("utf-8")
        depth = _depth(text)
        if depth > MAX_DEPTH:
            raise ValueError(f"nested {depth} deep, more than {MAX_DEPTH}")
        doc = json.loads(text, parse_constant=_no_constant, object_pairs_hook=_unique_keys)
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        why = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise VerificationError(
            f"manifest.json is not valid JSON: {why}", path=manifest_path, fix=_FIX
        ) from err
    if not isinstance(doc, dict):
        raise VerificationError("manifest.json must hold a JSON object", path=manifest_path, fix=_FIX)
    return doc


MAX_DEPTH = 32


def _depth(text: str) -> int:
    """How deeply ``text``'s arrays and objects nest (brackets inside strings not counted)."""
    stripped = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text)
    deepest = level = 0
    for ch in re.sub(r'[^\[\]{}]', "", stripped):
        level += 1 if ch in "[{" else -1
        deepest = max(deepest, level)
    return deepest


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a JSON number")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    doc = dict(pairs)
    if len(doc) != len(pairs):
        seen: set[str] = set()
        twice = next(k for k, _ in pairs if k in seen or seen.add(k))  # type: ignore[func-returns-value]
        raise ValueError(f"key {twice!r} appears twice in one object")
    return doc


def _check_schema(manifest: dict[str, Any], manifest_path: Path) -> None:
    """Every field the runtime reads, present and of its type (the manifest schema), before any is read."""
    problems = schema_problems(manifest, manifest_schema())
    if problems:
        raise VerificationError(
            f"manifest breaks its schema: {'; '.join(problems)}", path=manifest_path, fix=_FIX
        )


def _check_format(manifest: dict[str, Any], manifest_path: Path) -> None:
    if manifest.get("format") != FORMAT_NAME:
        raise VerificationError(
            f"format is {manifest.get('format')!r}, not {FORMAT_NAME!r}",
            path=manifest_path,
            fix="this is not a ladpipe policy artifact",
        )
    version = manifest.get("format_version")
    if type(version) is not int or version not in SUPPORTED_VERSIONS:
        supported = ", ".join(str(v) for v in sorted(SUPPORTED_VERSIONS))
        raise VerificationError(
            f"unknown format version {version!r} (this runtime reads {supported})",
            path=manifest_path,
            fix="install the ladpipe runtime that wrote it, or re-export",
        )


def safe_relpath(path: object) -> str | None:
    """Why ``path`` is not a safe relative POSIX path inside the folder, or ``None`` when it is."""
    if not isinstance(path, str) or not path:
        return f"file path {path!r} is not a non-empty string"
    pure = PurePosixPath(path)
    if "\\" in path or "\x00" in path or pure.is_absolute() or path.startswith("~"):
        return f"file path {path!r} is absolute or not a POSIX path"
    if any(part in ("..", ".", "") for part in path.split("/")):
        return f"file path {path!r} leaves the artifact folder or is not normalised"
    if pure.suffix not in ALLOWED_SUFFIXES:
        return f"file {path!r} is not an allowed data file ({', '.join(ALLOWED_SUFFIXES)} only)"
    return None


def _check_listing(manifest: dict[str, Any], manifest_path: Path) -> set[str]:
    files = manifest.get("files")
    if not isinstance(files, list) or not files:
        raise VerificationError("manifest lists no files", path=manifest_path, fix=_FIX)
    problems: list[str] = []
    listed: set[str] = set()
    for entry in files:
        if not isinstance(entry, dict) or not {"path", "sha256", "size"} <= set(entry):
            problems.append(f"file entry {entry!r} needs path, sha256 and size")
            continue
        why = safe_relpath(entry["path"])
        if why is None and entry["path"] in (MANIFEST, SIGNATURE):
            why = f"file path {entry['path']!r} is reserved"
        if why is None and entry["path"] in listed:
            why = f"file {entry['path']!r} is listed twice"
        if why is not None:
            problems.append(why)
        else:
            listed.add(entry["path"])
    if problems:
        raise VerificationError("; ".join(problems), path=manifest_path, fix=_FIX)
    return listed


def _unlisted(root: Path, listed: set[str]) -> list[str]:
    allowed_dirs = {str(PurePosixPath(p).parent) for p in listed} | {"."}
    problems: list[str] = []
    for dirpath, dirnames, filenames in os.walk(root):
        rel_dir = Path(dirpath).relative_to(root).as_posix()
        for name in sorted(dirnames):
            rel = f"{rel_dir}/{name}" if rel_dir != "." else name
            if Path(dirpath, name).is_symlink() or not any(
                d == rel or d.startswith(rel + "/") for d in allowed_dirs
            ):
                problems.append(f"unlisted folder or link {rel!r} in the artifact")
        dirnames[:] = [d for d in dirnames if not Path(dirpath, d).is_symlink()]
        for name in sorted(filenames):
            rel = f"{rel_dir}/{name}" if rel_dir != "." else name
            if rel in (MANIFEST, SIGNATURE) and not Path(dirpath, name).is_symlink():
                continue
            if rel == MARKER and not Path(dirpath, name).is_symlink() and is_marker(Path(dirpath, name)):
                continue  # ladpipe's output marker: fixed bytes, never loaded
            if rel not in listed:
                problems.append(
                    f"unlisted file {rel!r} in the artifact (only the manifest's files may be present)"
                )
            elif Path(dirpath, name).is_symlink():
                problems.append(f"file {rel!r} is a link, not a regular file")
    return problems


def _read_files(root: Path, files: list[dict[str, Any]]) -> tuple[dict[str, bytes], list[str]]:
    """Every listed file's bytes, read once and checked against its size and sha256, and the problems found."""
    problems: list[str] = []
    data: dict[str, bytes] = {}
    for entry in files:
        rel, size = entry["path"], entry["size"]
        try:
            blob = read_regular(root / rel, size)
        except OSError:
            problems.append(f"listed file {rel!r} is missing")
            continue
        except ValueError:
            problems.append(f"file {rel!r} is more than {size} bytes, the manifest says {size}")
            continue
        if len(blob) != size:
            problems.append(f"file {rel!r} is {len(blob)} bytes, the manifest says {size}")
            continue
        digest = sha256_bytes(blob)
        if digest != entry["sha256"]:
            problems.append(
                f"file {rel!r} has sha256 {digest[:12]}..., the manifest says {str(entry['sha256'])[:12]}..."
            )
            continue
        data[rel] = blob
    return data, problems
