"""Tampered artifacts are refused, each with one clear line, before any array is parsed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ladpipe.artifacts.signing import generate_keypair, sign_artifact
from ladpipe.cli import main
from ladpipe.errors import VerificationError
from ladpipe.runtime import AssistPolicy, verify_artifact
from ladpipe.runtime.format import content_hash


def _rewrite(path: Path, edit: object) -> None:
    manifest = json.loads((path / "manifest.json").read_text())
    edit(manifest)  # type: ignore[operator]
    (path / "manifest.json").write_text(json.dumps(manifest, indent=2))


def _first_npz(path: Path) -> Path:
    return sorted(path.glob("*.npz"))[0]


def test_intact_artifact_verifies(policy_dir: Path) -> None:
    manifest = verify_artifact(policy_dir, allow_unsigned=True)
    assert manifest["content_hash"] == content_hash(manifest)
    assert {f["path"] for f in manifest["files"]} == {p.name for p in policy_dir.glob("*.npz")}


def test_flipped_byte_is_refused(policy_dir: Path) -> None:
    target = _first_npz(policy_dir)
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0x01
    target.write_bytes(bytes(data))
    with pytest.raises(VerificationError, match=rf"file '{target.name}' has sha256 .* the manifest says"):
        AssistPolicy.load(policy_dir, allow_unsigned=True)


def test_swapped_files_are_refused(policy_dir: Path) -> None:
    a, b = sorted(policy_dir.glob("*.npz"))[:2]
    da, db = a.read_bytes(), b.read_bytes()
    a.write_bytes(db)
    b.write_bytes(da)
    with pytest.raises(VerificationError, match=r"is .* bytes, the manifest says|has sha256"):
        verify_artifact(policy_dir, allow_unsigned=True)


def test_extra_pickle_file_is_refused(policy_dir: Path) -> None:
    (policy_dir / "model.pkl").write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(VerificationError, match=r"unlisted file 'model.pkl'"):
        AssistPolicy.load(policy_dir, allow_unsigned=True)


def test_listed_pickle_with_right_hash_is_still_refused(policy_dir: Path) -> None:
    import hashlib

    payload = b"\x80\x04K\x01."
    (policy_dir / "model.pkl").write_bytes(payload)
    _rewrite(
        policy_dir,
        lambda m: m["files"].append(
            {"path": "model.pkl", "sha256": hashlib.sha256(payload).hexdigest(), "size": len(payload)}
        ),
    )
    with pytest.raises(VerificationError, match=r"not an allowed data file"):
        verify_artifact(policy_dir, allow_unsigned=True)


@pytest.mark.parametrize("bad", ["../escape.npz", "/etc/passwd.npz", "sub/../../x.npz", "a\\b.npz"])
def test_path_leaving_the_folder_is_refused(policy_dir: Path, bad: str) -> None:
    _rewrite(policy_dir, lambda m: m["files"].__setitem__(0, {**m["files"][0], "path": bad}))
    with pytest.raises(VerificationError, match=r"leaves the artifact folder|absolute or not a POSIX path"):
        verify_artifact(policy_dir, allow_unsigned=True)


def test_unknown_format_version_is_refused(policy_dir: Path) -> None:
    _rewrite(policy_dir, lambda m: m.__setitem__("format_version", 99))
    with pytest.raises(VerificationError, match=r"unknown format version 99 \(this runtime reads 1\)"):
        AssistPolicy.load(policy_dir, allow_unsigned=True)


def test_edited_manifest_content_is_refused(policy_dir: Path) -> None:
    _rewrite(policy_dir, lambda m: m["limits"].__setitem__("assist_ang", [-9.0, 9.0]))
    with pytest.raises(VerificationError, match=r"content hash"):
        verify_artifact(policy_dir, allow_unsigned=True)


def test_symlink_is_refused(policy_dir: Path, tmp_path: Path) -> None:
    target = _first_npz(policy_dir)
    outside = tmp_path / "outside.npz"
    outside.write_bytes(target.read_bytes())
    target.unlink()
    target.symlink_to(outside)
    with pytest.raises(VerificationError, match=r"is a link|is missing"):
        verify_artifact(policy_dir, allow_unsigned=True)


def test_object_array_is_refused_even_with_a_matching_hash(policy_dir: Path) -> None:
    import hashlib

    target = _first_npz(policy_dir)
    np.savez(target, columns=np.array([object()], dtype=object))  # needs pickle to load
    digest = hashlib.sha256(target.read_bytes()).hexdigest()

    def fix(m: dict) -> None:  # type: ignore[type-arg]
        for f in m["files"]:
            if f["path"] == target.name:
                f.update(sha256=digest, size=target.stat().st_size)
        m["content_hash"] = content_hash(m)

    _rewrite(policy_dir, fix)
    with pytest.raises(VerificationError, match=r"cannot load arrays|only numbers"):
        AssistPolicy.load(policy_dir, allow_unsigned=True)


def test_signature_round_trip_and_bad_signature(policy_dir: Path, tmp_path: Path) -> None:
    key = tmp_path / "lab.key"
    pub = generate_keypair(key)
    assert pub == key.with_name("lab.key.pub")
    sign_artifact(policy_dir, key)
    assert verify_artifact(policy_dir, public_key=pub)["name"] == "assist-policy"
    other = tmp_path / "other.key"
    generate_keypair(other)
    with pytest.raises(VerificationError, match=r"bad signature"):
        verify_artifact(policy_dir, public_key=tmp_path / "other.key.pub")
    _rewrite(policy_dir, lambda m: m.__setitem__("version", "9.9.9"))  # signed bytes changed
    with pytest.raises(VerificationError, match=r"bad signature"):
        AssistPolicy.load(policy_dir, public_key=pub)


def test_unsigned_artifact_is_refused_when_a_key_is_required(policy_dir: Path, tmp_path: Path) -> None:
    key = tmp_path / "lab.key"
    generate_keypair(key)
    with pytest.raises(VerificationError, match=r"not signed"):
        verify_artifact(policy_dir, public_key=tmp_path / "lab.key.pub")


def test_cli_verify_prints_one_line(policy_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as ok:
        main(["verify", str(policy_dir), "--allow-unsigned"])
    assert ok.value.code in (0, None)
    assert capsys.readouterr().out.startswith("ok: assist-policy 0.1.0")
    (policy_dir / "evil.pkl").write_bytes(b"x")
    with pytest.raises(SystemExit) as bad:
        main(["verify", str(policy_dir), "--allow-unsigned"])
    err = capsys.readouterr().err.strip()
    assert bad.value.code == 1
    assert err.startswith("error: ") and "unlisted file 'evil.pkl'" in err and "\n" not in err


def test_cli_sign_then_verify_with_key(
    policy_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key = tmp_path / "k.pem"
    with pytest.raises(SystemExit) as made:
        main(["keygen", str(key)])
    assert made.value.code in (0, None)
    assert not (policy_dir / "manifest.json.sig").exists()  # keygen touches no artifact
    with pytest.raises(SystemExit) as signed:
        main(["sign", str(policy_dir), "--key", str(key)])
    assert signed.value.code in (0, None)
    with pytest.raises(SystemExit) as ok:
        main(["verify", str(policy_dir), "--key", str(tmp_path / "k.pem.pub")])
    assert ok.value.code in (0, None)


def test_keygen_never_replaces_a_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A lab key replaced by accident orphans every signature made with it: keygen refuses an existing KEY or
    KEY.pub, one line, and leaves both as they were."""
    key = tmp_path / "keys" / "lab.key"
    with pytest.raises(SystemExit) as made:
        main(["keygen", str(key)])
    assert made.value.code in (0, None)
    out = capsys.readouterr().out
    assert str(key) in out and str(key) + ".pub" in out
    private, public = key.read_bytes(), (tmp_path / "keys" / "lab.key.pub").read_bytes()
    assert private.startswith(b"-----BEGIN PRIVATE KEY-----") and public.startswith(b"-----BEGIN PUBLIC KEY-----")
    (tmp_path / "lone.key.pub").write_bytes(public)  # a public key whose private key lives elsewhere
    for target in (key, tmp_path / "lone.key"):
        with pytest.raises(SystemExit) as refused:
            main(["keygen", str(target)])
        err = capsys.readouterr().err.strip()
        assert refused.value.code == 1 and err.startswith("error: ") and "\n" not in err
        assert "already exists" in err
    assert key.read_bytes() == private and (tmp_path / "keys" / "lab.key.pub").read_bytes() == public
    assert not (tmp_path / "lone.key").exists()


def test_sign_generate_is_refused_with_the_new_steps(
    policy_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``sign --generate`` signed the DVC-tracked policy in place as a side effect of making a key; it now
    names keygen and release, and neither makes a key nor signs."""
    key = tmp_path / "k.pem"
    with pytest.raises(SystemExit) as refused:
        main(["sign", str(policy_dir), "--key", str(key), "--generate"])
    err = capsys.readouterr().err.strip()
    assert refused.value.code == 1 and err.startswith("error: ") and "\n" not in err
    assert "`ladpipe keygen KEY`" in err and "`ladpipe release`" in err
    assert not key.exists() and not (policy_dir / "manifest.json.sig").exists()
