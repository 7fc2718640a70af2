"""Release tags: ``<name>@vX.Y.Z``, the GTO convention that ``dvc artifacts get URL NAME --rev vX.Y.Z``
resolves.

Release steps (after ``ladpipe train`` wrote ``models/<name>/`` and ``dvc.yaml`` declares it under
``artifacts:``): ``dvc push``, ``git commit``, then :func:`tag_release` (an *annotated* tag: DVC ignores
lightweight ones) and ``git push --tags``.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from ladpipe.errors import UsageError
from ladpipe.runtime.format import MANIFEST

__all__ = ["release_tag", "tag_release"]


def release_tag(name: str, version: str) -> str:
    """The git tag of ``name`` at ``version``: ``assist-policy@v0.1.0``."""
    return f"{name}@v{version.removeprefix('v')}"


def tag_release(repo: Path, artifact_dir: Path, *, rev: str = "HEAD") -> str:
    """Create the annotated tag for the artifact's manifest name and version at ``rev``; returns the tag."""
    manifest = json.loads((artifact_dir / MANIFEST).read_text(encoding="utf-8"))
    tag = release_tag(str(manifest["name"]), str(manifest["version"]))
    message = f"Release {tag} ({manifest['content_hash']})"
    done = subprocess.run(
        ["git", "tag", "-a", tag, "-m", message, rev], cwd=repo, capture_output=True, text=True, check=False
    )
    if done.returncode != 0:
        raise UsageError(
            f"git tag failed: {done.stderr.strip()}",
            path=repo,
            fix="bump policy.version in params.yaml if this version is already tagged",
        )
    return tag
