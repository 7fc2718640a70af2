"""Ed25519 signatures over ``manifest.json``: a chair can insist on policies signed by its lab.

The signature file ``manifest.json.sig`` holds the base64 of the 64-byte ed25519 signature of the manifest's
exact
bytes. Since the manifest lists every file's sha256, signing it signs the whole artifact. ``cryptography`` is
imported only when a signature is checked.
"""

from __future__ import annotations

import base64
import binascii
from pathlib import Path

from ladpipe.errors import VerificationError

__all__ = ["load_public_key_bytes", "verify_signature"]


def load_public_key_bytes(key: Path) -> bytes:
    """The raw 32-byte ed25519 public key from a PEM file (``ladpipe sign --generate`` writes ``KEY.pub``)."""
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
            fix="pass the KEY.pub written by `ladpipe sign --generate`",
        ) from err
    if not isinstance(loaded, Ed25519PublicKey):
        raise VerificationError(
            "the public key is not an ed25519 key",
            path=key,
            fix="pass the KEY.pub written by `ladpipe sign --generate`",
        )
    return loaded.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def verify_signature(manifest_bytes: bytes, signature_path: Path, public_key: Path) -> None:
    """Raise :class:`VerificationError` unless ``signature_path`` signs ``manifest_bytes`` under
    ``public_key``."""
    raw_key = load_public_key_bytes(public_key)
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
    try:
        Ed25519PublicKey.from_public_bytes(raw_key).verify(signature, manifest_bytes)
    except InvalidSignature as err:
        raise VerificationError(
            f"bad signature: the manifest was not signed by the key {public_key.name} "
            "or was changed after signing",
            path=signature_path,
            fix="fetch the artifact again or use the lab's public key",
        ) from err
