"""The lab's ed25519 key pair (``ladpipe keygen``) and signing an artifact's manifest with it (``ladpipe sign``,
and ``ladpipe release`` for the DVC-tracked policy); the chair checks the signature with the public key
(``ladpipe verify --key``, ``AssistPolicy.load(public_key=...)``).

Creating a key touches no artifact: signing ``models/assist-policy`` by hand changes a DVC output after its stage
ran, which leaves the stage (and every stage after it) out of date until ``dvc checkout`` restores it;
``ladpipe release`` signs and records the signed bytes in ``dvc.lock`` in one step.
"""

from __future__ import annotations

import base64
from pathlib import Path

from ladpipe.errors import UsageError
from ladpipe.io import atomic_path
from ladpipe.runtime.format import MANIFEST, SIGNATURE
from ladpipe.runtime.verify import read_artifact

__all__ = ["generate_keypair", "sign_artifact"]


def generate_keypair(key: str | Path) -> Path:
    """Write a new private key ``key`` (PEM, mode 0600) and its public key ``key.pub``; returns the public
    path. Refuses when either exists: a lab key replaced by accident orphans every signature made with it."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    key = Path(key)
    pub_path = key.with_name(key.name + ".pub")
    for path in (key, pub_path):
        if path.exists() or path.is_symlink():
            raise UsageError("the key already exists, and keygen never replaces a key", path=path,
                             fix="sign with it as it is, or pick a new path for a new key")
    private = Ed25519PrivateKey.generate()
    pem = private.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    pub = private.public_key().public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    with atomic_path(key, mode=0o600) as tmp:
        tmp.write_bytes(pem)
    with atomic_path(pub_path) as tmp:
        tmp.write_bytes(pub)
    return pub_path


def sign_artifact(artifact_dir: str | Path, key: str | Path) -> Path:
    """Verify ``artifact_dir``, then write ``manifest.json.sig`` signed with private key ``key`` (made once by
    :func:`generate_keypair`, ``ladpipe keygen``); returns it::

        from ladpipe.artifacts import sign_artifact
        sig = sign_artifact("exports/assist-policy", "/secure/lab.key")
        print(sig, "verify with /secure/lab.key.pub")
    """
    artifact_dir, key = Path(artifact_dir), Path(key)
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    read_artifact(artifact_dir)  # what is about to be signed, whole (a signature it has is about to be replaced)
    try:
        private = serialization.load_pem_private_key(key.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as err:
        why = err.strerror if isinstance(err, OSError) and err.strerror else str(err).splitlines()[0]
        raise UsageError(
            f"cannot read the private key ({why})",
            path=key,
            fix="create one with `ladpipe keygen KEY`",
        ) from err
    if not isinstance(private, Ed25519PrivateKey):
        raise UsageError("the private key is not an ed25519 key", path=key, fix="create one with `ladpipe keygen KEY`")
    signature = private.sign((artifact_dir / MANIFEST).read_bytes())
    out = artifact_dir / SIGNATURE
    with atomic_path(out) as tmp:
        tmp.write_bytes(base64.b64encode(signature) + b"\n")
    return out
