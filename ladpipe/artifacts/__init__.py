"""ladpipe.artifacts: export fitted pipelines as verified, versioned, signable policy artifacts.

``train_and_export`` is the ``policy`` stage; ``export_policy`` writes any fitted pipeline; ``generate_keypair``
makes the lab's ed25519 key pair (``ladpipe keygen``); ``sign_artifact`` adds a signature; ``release`` signs,
records the signed bytes in DVC and tags ``<name>@vX.Y.Z`` for ``dvc artifacts get``. The wheelchair side
(loading, verifying, predicting) is :mod:`ladpipe.runtime`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ladpipe.artifacts.export import export_policy
    from ladpipe.artifacts.release import release, release_tag, tag_release
    from ladpipe.artifacts.signing import generate_keypair, sign_artifact
    from ladpipe.artifacts.train import policy_meta, train_and_export

__all__ = [
    "export_policy",
    "generate_keypair",
    "policy_meta",
    "release",
    "release_tag",
    "sign_artifact",
    "tag_release",
    "train_and_export",
]

_HOME = {
    "export_policy": "export",
    "release": "release",
    "release_tag": "release",
    "tag_release": "release",
    "generate_keypair": "signing",
    "sign_artifact": "signing",
    "policy_meta": "train",
    "train_and_export": "train",
}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        return getattr(importlib.import_module(f"ladpipe.artifacts.{_HOME[name]}"), name)
    raise AttributeError(f"module 'ladpipe.artifacts' has no attribute {name!r}")
