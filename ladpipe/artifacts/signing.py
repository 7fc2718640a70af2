"""Sign an artifact's manifest with the lab's ed25519 key (``ladpipe sign``); the chair checks it with the
public key (``ladpipe verify --key``, ``AssistPolicy.load(public_key=...)``)."""

from __future__ import annotations

import base64
from pathlib import Path

from ladpipe.errors import UsageError
from ladpipe.io import atomic_path
from ladpipe.runtime.format import MANIFEST, SIGNATURE
from ladpipe.runtime.verify import read_artifact

__all__ = ["generate_keypair", "sign_artifact"]


def generate_keypair(key: Path) -> Path:
    """Write a new private key ``key`` (PEM, mode 0600) and its public key ``key.pub``; returns the public
    path."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    if key.exists() or key.is_symlink():
        raise UsageError(
            "the key already exists", path=key, fix="drop --generate to use it, or pick a new path"
        )
    private = Ed25519PrivateKey.generate()
    pem = private.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    pub = private.public_key().public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    with atomic_path(key, mode=0o600) as tmp:
        tmp.write_bytes(pem)
    pub_path = key.with_name(key.name + ".pub")
    with atomic_path(pub_path) as tmp:
        tmp.write_bytes(pub)
    return pub_path


def sign_artifact(artifact_dir: str | Path, key: str | Path, *, generate: bool = False) -> Path:
    """Verify ``artifact_dir``, then write ``manifest.json.sig`` signed with private key ``key``; returns
    it. ``generate``: create the key pair (``key``, ``key.pub``) first when ``key`` does not exist::

        from ladpipe.artifacts import sign_artifact
        sig = sign_artifact("models/assist-policy", "keys/lab.pem", generate=True)
        print(sig, "verify with keys/lab.pem.pub")
    """
    artifact_dir, key = Path(artifact_dir), Path(key)
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    if generate and not key.exists():
        generate_keypair(key)
    read_artifact(artifact_dir)  # what is about to be signed, whole (a signature it has is about to be replaced)
    try:
        private = serialization.load_pem_private_key(key.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as err:
        why = err.strerror if isinstance(err, OSError) and err.strerror else str(err).splitlines()[0]
        raise UsageError(
            f"cannot read the private key ({why})",
            path=key,
            fix="create one with `ladpipe sign ARTIFACT --key KEY --generate`",
        ) from err
    if not isinstance(private, Ed25519PrivateKey):
        raise UsageError("the private key is not an ed25519 key", path=key, fix="create one with --generate")
    signature = private.sign((artifact_dir / MANIFEST).read_bytes())
    out = artifact_dir / SIGNATURE
    with atomic_path(out) as tmp:
        tmp.write_bytes(base64.b64encode(signature) + b"\n")
    return out
