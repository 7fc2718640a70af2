"""Ed25519 signatures over ``manifest.json``: a chair can insist on policies signed by its lab.

The signature file ``manifest.json.sig`` holds the base64 of the 64-byte ed25519 signature of the manifest's
exact
bytes. Since the manifest lists every file's sha256, signing it signs the whole artifact. ``cryptography`` is
imported only when a signature is checked.
"""

from __future__ import annotations

import base64
import binascii
import os
from pathlib import Path

from ladpipe.errors import VerificationError

__all__ = ["TRUST_ENV", "load_public_key_bytes", "trusted_keys", "verify_signature"]

TRUST_ENV = "LADPIPE_TRUSTED_KEYS"
"""The chair's trust store when none is passed: a folder of the lab's public keys (``*.pub``) or one key."""


def trusted_keys(trust: str | Path | None = None) -> list[Path]:
    """The public keys of the trust store ``trust`` (else :data:`TRUST_ENV`'s): a folder's ``*.pub`` files,
    or one key file; ``[]`` when neither is set."""
    where = trust if trust is not None else os.environ.get(TRUST_ENV) or None
    if where is None:
        return []
    store = Path(where)
    if store.is_dir():
        keys = sorted(p for p in store.glob("*.pub") if p.is_file())
        if not keys:
            raise VerificationError(
                "the trust store holds no public key (*.pub)", path=store, fix="copy the lab's KEY.pub into it"
            )
        return keys
    if not store.is_file():
        raise VerificationError(
            "the trust store is missing", path=store, fix=f"point --trust or {TRUST_ENV} at the lab's public keys"
        )
    return [store]


def load_public_key_bytes(key: Path) -> bytes:
    """The raw 32-byte ed25519 public key from a PEM file (``ladpipe keygen KEY`` writes ``KEY.pub``)."""
    try:
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
    except ImportError as err:  # pragma: no cover - depends on the install
        raise VerificationError(
            "checking a signature needs the 'cryptography' package",
            path=key,
            fix="pip install 'ladpipe[runtime]'",
        ) from err
    try:
        loaded = serialization.load_pem_public_key(key.read_bytes())
    except (OSError, ValueError) as err:
        raise VerificationError(
            f"cannot read the public key: {err}",
            path=key,
            fix="pass the KEY.pub written by `ladpipe keygen KEY`",
        ) from err
    if not isinstance(loaded, Ed25519PublicKey):
        raise VerificationError(
            "the public key is not an ed25519 key",
            path=key,
            fix="pass the KEY.pub written by `ladpipe keygen KEY`",
        )
    return loaded.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def verify_signature(manifest_bytes: bytes, signature_path: Path, public_key: Path | list[Path]) -> None:
    """Raise :class:`VerificationError` unless ``signature_path`` signs ``manifest_bytes`` under
    ``public_key`` (or under one of a trust store's keys)."""
    keys = public_key if isinstance(public_key, list) else [public_key]
    raw_keys = [load_public_key_bytes(k) for k in keys]
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    if not signature_path.is_file() or signature_path.is_symlink():
        raise VerificationError(
            "the artifact is not signed",
            path=signature_path,
            fix="sign it with `ladpipe sign ARTIFACT --key KEY`",
        )
    try:
        signature = base64.b64decode(signature_path.read_bytes().strip(), validate=True)
    except (OSError, binascii.Error, ValueError) as err:
        raise VerificationError(
            "the signature file is not base64",
            path=signature_path,
            fix="re-sign the artifact with `ladpipe sign`",
        ) from err
    for raw_key in raw_keys:
        try:
            Ed25519PublicKey.from_public_bytes(raw_key).verify(signature, manifest_bytes)
        except InvalidSignature:
            continue
        return
    names = ", ".join(k.name for k in keys)
    raise VerificationError(
        f"bad signature: the manifest was not signed by the key {names} or was changed after signing",
        path=signature_path,
        fix="fetch the artifact again or use the lab's public key",
    )
