"""Releases: sign the policy with a key kept outside the repository, record the signed bytes in DVC, tag.

The tag is ``<name>@vX.Y.Z``, the GTO convention ``dvc artifacts get URL NAME --rev vX.Y.Z`` resolves (``--rev``
takes the version; the whole tag is a git revision, for ``dvc get URL PATH --rev NAME@vX.Y.Z``). It is an
*annotated* tag: DVC ignores lightweight ones.

:func:`release` is ``ladpipe release``. Signing adds ``manifest.json.sig`` to a DVC output after its stage ran;
without ``dvc commit`` the lock would still name the unsigned folder and ``dvc push`` would ship that. So a release
starts from a workspace where every stage is up to date and git has nothing uncommitted, signs, commits the
stages' new hashes (the signature is the only change), commits ``dvc.lock``, tags that commit and pushes.

A stage whose output is modified while its dependencies, parameters and command are not was changed by hand
(most often: the policy signed with ``ladpipe sign`` in place). ``dvc repro`` would rerun it and every stage after
it; ``dvc checkout --force`` restores the bytes ``dvc.lock`` records, and the refusal says so.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ladpipe.errors import UsageError
from ladpipe.io import read_json
from ladpipe.runtime.format import MANIFEST

__all__ = ["KEY_ENV", "Release", "hand_changed", "release", "release_tag", "resolve_key", "stale_error", "tag_release"]

#: The environment variable naming the lab's private signing key (``params.yaml``'s ``release.key`` otherwise).
KEY_ENV = "LADPIPE_SIGNING_KEY"


@dataclass(frozen=True)
class Release:
    """What :func:`release` did: the tag, the commit it points at, the signature, whether it was pushed."""

    tag: str
    commit: str
    signature: Path
    pushed: bool


def release_tag(name: str, version: str) -> str:
    """The git tag of ``name`` at ``version``: ``assist-policy@v0.1.0``."""
    return f"{name}@v{version.removeprefix('v')}"


def _tag_for(artifact_dir: Path) -> tuple[str, str]:
    manifest = read_json(artifact_dir / MANIFEST, fix="point at the policy artifact (`ladpipe train` writes it)",
                         error=UsageError)
    return release_tag(str(manifest["name"]), str(manifest["version"])), str(manifest["content_hash"])


def tag_release(repo: Path, artifact_dir: Path, *, rev: str = "HEAD") -> str:
    """Create the annotated tag for the artifact's manifest name and version at ``rev``; returns the tag."""
    tag, content = _tag_for(artifact_dir)
    _git(repo, "tag", "-a", tag, "-m", f"Release {tag} ({content})", rev,
         fix="bump policy.version in params.yaml if this version is already tagged")
    return tag


def resolve_key(repo: Path, key: Path | None, params_path: Path | None = None) -> Path:
    """The private key to sign with: ``key``, else ``$LADPIPE_SIGNING_KEY``, else ``release.key`` of
    ``params_path``; refused when it is missing or lies inside the repository ``repo`` (a key there is one
    ``git add -A`` from being published)."""
    chosen = key or (Path(os.environ[KEY_ENV]) if os.environ.get(KEY_ENV) else None)
    if chosen is None:
        from ladpipe.params import load_params

        chosen = load_params(params_path).release.key
    if chosen is None:
        raise UsageError(
            "no signing key given", path=repo,
            fix=f"pass --key, set {KEY_ENV} or params.yaml release.key to a private key outside the repository",
        )
    if not chosen.is_file():
        raise UsageError("the signing key does not exist", path=chosen,
                         fix="create one outside the repository: `ladpipe keygen KEY`")
    if chosen.resolve().is_relative_to(repo.resolve()):
        raise UsageError("the private key lies inside the repository", path=chosen,
                         fix="move it outside the repository (e.g. ~/.config/ladpipe/lab.key) and point to it")
    return chosen


def release(repo: Path, artifact_dir: Path, key: Path, *, push: bool = True, git_remote: str | None = None) -> Release:
    """Sign ``artifact_dir`` (inside the DVC repository ``repo``) with ``key``, record it, tag it and push it.

    Refuses, before changing anything, when git has uncommitted changes, a stage is not up to date, or the tag
    exists. ``push`` runs ``dvc push`` (the default remote); ``git_remote`` also pushes the commit and the tag.
    """
    from ladpipe.artifacts.signing import sign_artifact

    artifact_dir = artifact_dir if artifact_dir.is_absolute() else repo / artifact_dir
    tag, _ = _tag_for(artifact_dir)
    if _git(repo, "tag", "--list", tag).strip():
        raise UsageError(f"{tag} is already tagged", path=repo, fix="bump policy.version in params.yaml")
    if _git(repo, "status", "--porcelain").strip():
        raise UsageError("the git workspace has uncommitted changes", path=repo,
                         fix="commit them first (git add -A && git commit), so the tag names what you release")
    stale = json.loads(_dvc(repo, "status", "--json") or "{}")
    if stale:
        raise stale_error(stale, repo)
    signature = sign_artifact(artifact_dir, key)
    _dvc(repo, "commit", "--force")  # the signature is the only change: every stage's lock entry takes it
    _git(repo, "add", "dvc.lock")
    _git(repo, "commit", "-q", "-m", f"Release {tag}: signed policy", fix="check git's user.name and user.email")
    tag = tag_release(repo, artifact_dir)
    if push:
        _dvc(repo, "push", fix=f"{tag} is tagged; add a default remote (dvc remote add -d NAME URL), then dvc push")
    if git_remote:
        _git(repo, "push", git_remote, "HEAD", tag, fix=f"then `git push {git_remote} HEAD {tag}`")
    return Release(tag, _git(repo, "rev-parse", "HEAD").strip(), signature, push)


def _changes(entries: Any) -> tuple[dict[str, str], dict[str, Any], bool]:
    """One stage's ``dvc status --json`` entries as (changed outputs, changed dependencies, anything else
    changed: its command, a new or removed dependency list)."""
    outs: dict[str, str] = {}
    deps: dict[str, Any] = {}
    other = False
    for entry in entries if isinstance(entries, list) else [entries]:
        if not isinstance(entry, dict):
            other = True  # "changed command", "always changed", ...
            continue
        for kind, what in entry.items():
            if kind == "changed outs" and isinstance(what, dict):
                outs.update({str(k): str(v) for k, v in what.items()})
            elif kind == "changed deps" and isinstance(what, dict):
                deps.update({str(k): v for k, v in what.items()})
            else:
                other = True
    return outs, deps, other


def hand_changed(status: Mapping[str, Any]) -> list[str]:
    """The outputs in ``dvc status --json``'s answer that were changed by hand: modified where their stage's
    dependencies, parameters and command are all unchanged."""
    found: set[str] = set()
    for entries in status.values():
        outs, deps, other = _changes(entries)
        if not deps and not other:
            found.update(path for path, how in outs.items() if how == "modified")
    return sorted(found)


def stale_error(status: Mapping[str, Any], repo: Path) -> UsageError:
    """Why a release cannot start from this ``dvc status --json`` answer, and the fix: ``dvc checkout --force`` for
    outputs changed by hand (``dvc repro`` would retrain), then ``dvc repro`` for stages stale on their own."""
    stages = ", ".join(sorted(status))
    by_hand = hand_changed(status)
    if not by_hand:
        return UsageError(f"stages not up to date: {stages}", path=repo, fix="run `dvc repro` first")
    own = []  # stages stale for a reason other than a hand-changed output (theirs or an upstream one)
    for stage, entries in sorted(status.items()):
        outs, deps, other = _changes(entries)
        if other or set(deps) - set(by_hand) or set(outs) - set(by_hand):
            own.append(stage)
    paths = " ".join(by_hand)
    # --force: without it dvc refuses to remove files it has no copy of, such as a hand-made signature
    checkout = f"`dvc checkout --force {paths}` discards the change and restores what dvc.lock records"
    then = f", then run `dvc repro` for {', '.join(own)}" if own else ", then run `ladpipe release`"
    was = "was" if len(by_hand) == 1 else "were"
    return UsageError(
        f"stages not up to date: {stages}: {', '.join(by_hand)} {was} changed by hand while the inputs of the "
        "stage that wrote it did not change (signed with `ladpipe sign`, say)", path=repo, fix=checkout + then)


def _git(repo: Path, *args: str, fix: str = "see git's message") -> str:
    return _run(["git", *args], repo, fix)


def _dvc(repo: Path, *args: str, fix: str = "see dvc's message") -> str:
    return _run([sys.executable, "-m", "dvc", *args], repo, fix)


def _run(cmd: list[str], repo: Path, fix: str) -> str:
    done = subprocess.run(cmd, cwd=repo, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        last = (done.stderr.strip() or done.stdout.strip()).splitlines()[-1:] or ["no output"]
        raise UsageError(f"{' '.join(cmd[2:] if cmd[0] == sys.executable else cmd)} failed: {last[0]}",
                         path=repo, fix=fix)
    return done.stdout
