"""The artifact format on disk: names, versions and the canonical hashing both ends agree on.

An artifact is a folder with ``manifest.json`` (what it is, and every data file's sha256 and size), the data
files
it lists (``.npz`` arrays only, loaded with ``allow_pickle=False``) and, optionally, ``manifest.json.sig`` (an
ed25519 signature over the manifest's bytes). Nothing else may be in the folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "ALLOWED_SUFFIXES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "HASH_KEY",
    "MANIFEST",
    "MAX_MANIFEST_BYTES",
    "SEMVER",
    "SIGNATURE",
    "SUPPORTED_VERSIONS",
    "canonical_json",
    "content_hash",
    "read_regular",
    "sha256_bytes",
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
#: A manifest's ``version``: a semantic version (major, minor, patch, pre-release, build), the groups in order.
SEMVER = re.compile(r"^(0|[1-9]\d*)\.(0|[1-9]\d*)\.(0|[1-9]\d*)(?:-([0-9A-Za-z.-]+))?(?:\+([0-9A-Za-z.-]+))?$")


def canonical_json(obj: Any, *, default: Callable[[Any], Any] | None = None) -> bytes:
    """Sorted keys, no whitespace, UTF-8: the bytes that hashes and signatures are taken over, here and in the
    pipeline's caches. ``default`` turns what JSON cannot hold into something it can (as in :func:`json.dumps`);
    without it such a value, like NaN or infinity, is refused."""
    return json.dumps(
        obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False, default=default
    ).encode()


def content_hash(manifest: dict[str, Any]) -> str:
    """``sha256:<hex>`` over every field of a manifest but the hash itself (canonical JSON), so no field,
    not a topic name nor a rate, can change unnoticed; the signature, in its own file, signs the bytes."""
    body = {key: value for key, value in manifest.items() if key != HASH_KEY}
    return "sha256:" + hashlib.sha256(canonical_json(body)).hexdigest()


def sha256_bytes(data: bytes) -> str:
    """Hex sha256 of bytes already in memory (what :func:`read_regular` returned; a file on disk:
    :func:`ladpipe.io.sha256_file`)."""
    return hashlib.sha256(data).hexdigest()


def read_regular(path: Path, limit: int) -> bytes:
    """The bytes of the regular file ``path``, read once: a check over them holds for whatever parses them,
    however the file changes afterwards. A link (``path`` itself) is not followed.

    Raises :class:`OSError` (missing, a link, not a regular file, unreadable) or :class:`ValueError` (more
    than ``limit`` bytes); the caller names the file and the fix.
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        info = os.fstat(fh.fileno())
        if not stat.S_ISREG(info.st_mode):
            raise OSError("not a regular file")
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"more than {limit} bytes")
    return data
