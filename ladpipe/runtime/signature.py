"""Ed25519 signatures over ``manifest.json``: a chair can insist on policies signed by its lab.

The signature file ``manifest.json.sig`` holds the base64 of the 64-byte ed25519 signature of the manifest's
exact bytes. Since the manifest lists every file's sha256, signing it signs the whole artifact. ``cryptography``
is imported only when a key is read or a signature is checked.

The trust store is a set of keys: in a folder, every ``*.pub`` that is a regular file holding an ed25519 public
key counts, and anything else named ``*.pub`` (a link, an RSA key, junk) is skipped with a one-line warning on
stderr, so one stray file neither locks the chair out nor lets a link lead the store outside its folder.
"""

from __future__ import annotations

import base64
import binascii
import os
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

from ladpipe.errors import VerificationError
from ladpipe.runtime.format import read_regular

__all__ = ["TRUST_ENV", "PublicKey", "load_public_key", "trust_store", "trusted_keys", "verify_signature"]

TRUST_ENV = "LADPIPE_TRUSTED_KEYS"
"""The chair's trust store when none is passed: a folder of the lab's public keys (``*.pub``) or one key."""


#: A public key file is a few hundred bytes of PEM; anything larger is not one.
MAX_KEY_BYTES = 64 * 1024
_KEY_FIX = "pass the KEY.pub written by `ladpipe keygen KEY`"


@dataclass(frozen=True)
class PublicKey:
    """An ed25519 public key and the file it was read from (named in messages)."""

    path: Path
    raw: bytes


def trust_store(trust: str | Path | None = None) -> Path | None:
    """Where the trust store is: ``trust``, else :data:`TRUST_ENV`'s value; ``None`` when neither is set (an
    empty variable counts as unset)."""
    where = trust if trust is not None else os.environ.get(TRUST_ENV) or None
    return None if where is None else Path(where)


def trusted_keys(trust: str | Path | None = None) -> list[PublicKey]:
    """The public keys of the trust store (:func:`trust_store`): a folder's ``*.pub`` files that are ed25519
    public keys (others skipped, each with a warning line on stderr), or one key file; ``[]`` when no store
    is set."""
    store = trust_store(trust)
    if store is None:
        return []
    if store.is_dir():
        keys: list[PublicKey] = []
        for path in sorted(store.glob("*.pub")):
            try:
                keys.append(load_public_key(path))
            except VerificationError as err:
                print(f"warning: {path}: skipped, {err.what} (the trust store takes ed25519 KEY.pub files)",
                      file=sys.stderr)
        if not keys:
            raise VerificationError(
                "the trust store holds no public key (an ed25519 *.pub file)",
                path=store,
                fix="copy the lab's KEY.pub into it",
            )
        return keys
    if not store.is_file():
        raise VerificationError(
            "the trust store is missing", path=store, fix=f"point --trust or {TRUST_ENV} at the lab's public keys"
        )
    return [load_public_key(store, follow=True)]


def load_public_key(key: Path, *, follow: bool = False) -> PublicKey:
    """The ed25519 public key in a PEM file (``ladpipe keygen KEY`` writes ``KEY.pub``), read once; a
    link is refused unless ``follow`` (a key named on its own, not one found in a trust folder)."""
    try:
        from cryptography.exceptions import UnsupportedAlgorithm
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey
    except ImportError as err:  # pragma: no cover - depends on the install
        raise VerificationError(
            "checking a signature needs the 'cryptography' package",
            path=key,
            fix="pip install 'ladpipe[runtime]'",
        ) from err
    if key.is_symlink() and not follow:
        raise VerificationError("it is a link, not a key file", path=key, fix=_KEY_FIX)
    try:
        pem = read_regular(key.resolve() if follow else key, MAX_KEY_BYTES)
    except (OSError, ValueError) as err:
        why = (err.strerror if isinstance(err, OSError) else None) or str(err) or type(err).__name__
        raise VerificationError(f"cannot read the public key: {why}", path=key, fix=_KEY_FIX) from err
    try:
        with warnings.catch_warnings():  # a DSA key's deprecation warning would be a second line
            warnings.simplefilter("ignore")
            loaded = serialization.load_pem_public_key(pem)
    except (ValueError, UnsupportedAlgorithm) as err:
        raise VerificationError("not a PEM public key", path=key, fix=_KEY_FIX) from err
    if not isinstance(loaded, Ed25519PublicKey):
        raise VerificationError(
            f"the public key is not an ed25519 key ({type(loaded).__name__.removeprefix('_')})",
            path=key,
            fix=_KEY_FIX,
        )
    return PublicKey(key, loaded.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw))


def verify_signature(manifest_bytes: bytes, signature_path: Path, keys: list[PublicKey]) -> PublicKey:
    """The key of ``keys`` under which ``signature_path`` signs ``manifest_bytes``; raise
    :class:`VerificationError` when none does."""
    from cryptography.exceptions import InvalidSignature
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

    try:
        encoded = read_regular(signature_path, MAX_KEY_BYTES)
    except (OSError, ValueError) as err:
        raise VerificationError(
            "the artifact is not signed",
            path=signature_path,
            fix="sign it with `ladpipe sign ARTIFACT --key KEY`",
        ) from err
    try:
        signature = base64.b64decode(encoded.strip(), validate=True)
    except (binascii.Error, ValueError) as err:
        raise VerificationError(
            "the signature file is not base64",
            path=signature_path,
            fix="re-sign the artifact with `ladpipe sign`",
        ) from err
    for key in keys:
        try:
            Ed25519PublicKey.from_public_bytes(key.raw).verify(signature, manifest_bytes)
        except InvalidSignature:
            continue
        return key
    names = ", ".join(k.path.name for k in keys)
    raise VerificationError(
        f"bad signature: the manifest was not signed by the key {names} or was changed after signing",
        path=signature_path,
        fix="fetch the artifact again or use the lab's public key",
    )
