"""The artifact format on disk: names, versions and the canonical hashing both ends agree on.

An artifact is a folder with ``manifest.json`` (what it is, and every data file's sha256 and size), the data
files
it lists (``.npz`` arrays only, loaded with ``allow_pickle=False``) and, optionally, ``manifest.json.sig`` (an
ed25519 signature over the manifest's bytes). Nothing else may be in the folder.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

__all__ = [
    "ALLOWED_SUFFIXES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "HASH_KEY",
    "MANIFEST",
    "MAX_MANIFEST_BYTES",
    "SIGNATURE",
    "SUPPORTED_VERSIONS",
    "canonical_json",
    "content_hash",
    "sha256_file",
]

FORMAT_NAME = "ladpipe-policy"
FORMAT_VERSION = 1
SUPPORTED_VERSIONS = frozenset({1})
MANIFEST = "manifest.json"
SIGNATURE = "manifest.json.sig"
#: The only data files an artifact may list: plain arrays that load without executing code.
ALLOWED_SUFFIXES = (".npz",)
MAX_MANIFEST_BYTES = 4 * 1024 * 1024
#: The one manifest key the content hash cannot cover: the hash itself.
HASH_KEY = "content_hash"


def canonical_json(obj: Any) -> bytes:
    """Sorted keys, no whitespace, UTF-8: the bytes that hashes and signatures are taken over."""
    return json.dumps(
        obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    ).encode()


def content_hash(manifest: dict[str, Any]) -> str:
    """``sha256:<hex>`` over every field of a manifest but the hash itself (canonical JSON), so no field,
    not a topic name nor a rate, can change unnoticed; the signature, in its own file, signs the bytes."""
    body = {key: value for key, value in manifest.items() if key != HASH_KEY}
    return "sha256:" + hashlib.sha256(canonical_json(body)).hexdigest()


def sha256_file(path: Path, chunk: int = 1 << 20) -> str:
    """Hex sha256 of a file, streamed."""
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()
