"""Issue 28: what the chair trusts. A file swapped after its hash was checked is never what runs; an older
signed release put back is refused unless allowed; the trust store is a set of keys (junk, RSA and linked keys
skipped, each with a warning); ``--allow-unsigned`` never switches configured keys off."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ladpipe.artifacts.signing import generate_keypair, sign_artifact
from ladpipe.cli import main
from ladpipe.errors import VerificationError
from ladpipe.io import write_npz
from ladpipe.runtime import AssistPolicy
from ladpipe.runtime.accepted import STATE_ENV, STATE_FILE, state_path, version_key
from ladpipe.runtime.format import content_hash
from ladpipe.runtime.policy import load_arrays
from ladpipe.runtime.signature import TRUST_ENV


@pytest.fixture
def lab(tmp_path: Path) -> tuple[Path, Path]:
    """The lab's private key and a trust folder holding its public key."""
    key = tmp_path / "keys" / "lab.key"
    pub = generate_keypair(key)
    store = tmp_path / "trusted"
    store.mkdir()
    shutil.copy(pub, store / "lab.key.pub")
    return key, store


def _release(src: Path, dest: Path, version: str, key: Path | None, **fields: Any) -> Path:
    """A copy of ``src`` as ``version`` (and ``fields``), hashes recomputed, signed by ``key`` (unsigned:
    ``None``)."""
    out = Path(shutil.copytree(src, dest))
    (out / "manifest.json.sig").unlink(missing_ok=True)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest.update(version=version, **fields)
    manifest["content_hash"] = content_hash(manifest)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    if key is not None:
        sign_artifact(out, key)
    return out


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Exit code, stdout and stderr of ``ladpipe ARGV``."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out, err = capsys.readouterr()
    return int(exc.value.code or 0), out.strip(), err.strip()


def _one_error(code: int, err: str, *needles: str) -> None:
    assert code == 1, err
    assert err.startswith("error: ") and len(err.splitlines()) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


def _accepted() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(state_path().read_text())["artifacts"]
    return doc


# --- verified, then loaded again --------------------------------------------------------------------------


def test_a_file_swapped_during_load_never_runs(
    policy_dir: Path, problem: dict[str, Any], lab: tuple[Path, Path], tmp_path: Path, tally: Counter[str]
) -> None:
    """A same-size forged head swapped in and out while the chair loads: every load that succeeds runs the
    genuine coefficients (the arrays are parsed from the bytes that were hashed), the others are refused."""
    key, store = lab
    sign_artifact(policy_dir, key)
    manifest = json.loads((policy_dir / "manifest.json").read_text())
    target = policy_dir / manifest["pipeline"]["heads"][0]["file"]
    genuine = target.read_bytes()
    arrays = load_arrays(genuine, target)
    forged_arrays = {k: -a - 1 if a.dtype.kind == "f" else a for k, a in arrays.items()}
    staging = tmp_path / "staging"  # outside the artifact: no unlisted file appears in it
    staging.mkdir()
    write_npz(staging / "forged.npz", forged_arrays)
    forged = (staging / "forged.npz").read_bytes()
    assert len(forged) == len(genuine) and forged != genuine

    probe = problem["X"][:4]
    want, _ = AssistPolicy.load(policy_dir, trust=store).predict_features(probe)
    target.write_bytes(forged)
    with pytest.raises(VerificationError, match="has sha256"):
        AssistPolicy.load(policy_dir, trust=store)
    target.write_bytes(genuine)

    stop = threading.Event()
    swaps = 0

    def swapper() -> None:
        nonlocal swaps
        while not stop.is_set():
            for i, data in enumerate((forged, genuine)):
                tmp = staging / f"next{i}.npz"
                tmp.write_bytes(data)
                tmp.replace(target)
                swaps += 1

    thread = threading.Thread(target=swapper, daemon=True)
    thread.start()
    outcomes: Counter[str] = Counter()
    deadline = time.monotonic() + 2.0
    try:
        while time.monotonic() < deadline:
            try:
                policy = AssistPolicy.load(policy_dir, trust=store)
            except VerificationError:
                outcomes["refused"] += 1
                continue
            got, _ = policy.predict_features(probe)
            outcomes["genuine" if np.array_equal(got, want) else "forged"] += 1
    finally:
        stop.set()
        thread.join(timeout=5)
    tally["cases tried"] += sum(outcomes.values())
    tally["clean errors"] += outcomes["refused"]
    assert swaps > 10 and outcomes["genuine"] > 0, (swaps, outcomes)
    assert outcomes["forged"] == 0, outcomes


# --- rollbacks --------------------------------------------------------------------------------------------


def test_an_older_signed_release_is_refused_unless_allowed(
    policy_dir: Path, lab: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str],
    tally: Counter[str],
) -> None:
    key, store = lab
    new = _release(policy_dir, tmp_path / "new", "0.2.0", key)
    old = _release(policy_dir, tmp_path / "old", "0.1.0", key)
    assert AssistPolicy.load(new, trust=store).version == "0.2.0"
    assert _accepted()["assist-policy"]["version"] == "0.2.0"
    tally["cases tried"] += 3
    with pytest.raises(VerificationError, match=r"assist-policy 0\.1\.0 is older than 0\.2\.0"):
        AssistPolicy.load(old, trust=store)
    code, _, err = _cli(["verify", str(old), "--trust", str(store)], capsys)
    _one_error(code, err, "older than 0.2.0", "--allow-rollback", STATE_FILE)
    code, _, err = _cli(["replay", str(old), str(tmp_path / "any.mcap"), "--trust", str(store)], capsys)
    _one_error(code, err, "older than 0.2.0")
    tally["clean errors"] += 3
    code, out, err = _cli(["verify", str(old), "--trust", str(store), "--allow-rollback"], capsys)
    assert code == 0 and out.startswith("ok: assist-policy 0.1.0") and err == ""
    assert AssistPolicy.load(old, trust=store, allow_rollback=True).version == "0.1.0"
    assert _accepted()["assist-policy"]["version"] == "0.2.0"  # an allowed rollback is not recorded
    assert AssistPolicy.load(new, trust=store).version == "0.2.0"  # the newest still loads
    newer = _release(policy_dir, tmp_path / "newer", "0.10.0", key)  # numbers, not strings: 0.10 > 0.2
    assert AssistPolicy.load(newer, trust=store).version == "0.10.0"
    assert _accepted()["assist-policy"]["version"] == "0.10.0"


def test_another_artifact_under_an_accepted_version_is_refused(
    policy_dir: Path, lab: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str],
    tally: Counter[str],
) -> None:
    """A version names one artifact: a second, differently built 0.2.0 is refused; the same one loads again."""
    key, store = lab
    first = _release(policy_dir, tmp_path / "first", "0.2.0", key)
    rebuilt = _release(policy_dir, tmp_path / "rebuilt", "0.2.0", key, created="2031-01-01T00:00:00Z")
    AssistPolicy.load(first, trust=store)
    accepted = _accepted()["assist-policy"]
    tally["cases tried"] += 1
    code, _, err = _cli(["verify", str(rebuilt), "--trust", str(store)], capsys)
    _one_error(code, err, "not the artifact this chair accepted as 0.2.0", "higher version")
    tally["clean errors"] += 1
    assert AssistPolicy.load(first, trust=store).version == "0.2.0"
    assert AssistPolicy.load(rebuilt, trust=store, allow_rollback=True).version == "0.2.0"
    assert _accepted()["assist-policy"] == accepted


def test_pre_releases_rank_below_their_release() -> None:
    ordered = ["1.0.0-alpha", "1.0.0-alpha.1", "1.0.0-alpha.beta", "1.0.0-beta", "1.0.0-beta.2",
               "1.0.0-beta.11", "1.0.0-rc.1", "1.0.0", "1.0.1", "1.2.0", "1.10.0", "2.0.0"]
    assert sorted(ordered, key=version_key) == ordered  # the semver.org precedence example, and more
    assert version_key("1.0.0+lab.1") == version_key("1.0.0")  # build metadata has no precedence


def test_a_pre_release_after_its_release_is_a_rollback(
    policy_dir: Path, lab: tuple[Path, Path], tmp_path: Path
) -> None:
    key, store = lab
    AssistPolicy.load(_release(policy_dir, tmp_path / "rel", "1.0.0", key), trust=store)
    with pytest.raises(VerificationError, match=r"1\.0\.0-rc\.1 is older than 1\.0\.0"):
        AssistPolicy.load(_release(policy_dir, tmp_path / "rc", "1.0.0-rc.1", key), trust=store)


def test_only_a_trusted_signature_records_or_checks_versions(
    policy_dir: Path, lab: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An unsigned artifact's name and version are whatever its writer claimed: recording 99.0.0 from one
    would lock the chair out of every genuine release."""
    key, store = lab
    claim = _release(policy_dir, tmp_path / "claim", "99.0.0", None)
    code, out, _ = _cli(["verify", str(claim), "--allow-unsigned", "--json"], capsys)
    assert code == 0 and json.loads(out)["signature_checked"] is False
    assert not state_path().exists()
    genuine = _release(policy_dir, tmp_path / "genuine", "0.1.0", key)
    code, out, _ = _cli(["verify", str(genuine), "--trust", str(store), "--json"], capsys)
    assert code == 0 and json.loads(out)["signature_checked"] is True
    assert _accepted()["assist-policy"]["version"] == "0.1.0"
    assert AssistPolicy.load(claim, allow_unsigned=True).version == "99.0.0"  # unsigned: nothing to roll back


def test_the_state_lives_in_the_state_dir_and_a_broken_one_is_one_line(
    policy_dir: Path, lab: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    key, store = lab
    signed = _release(policy_dir, tmp_path / "signed", "0.3.0", key)
    state_dir = tmp_path / "chair" / "state"
    monkeypatch.setenv(STATE_ENV, str(state_dir))
    AssistPolicy.load(signed, trust=store)
    doc = json.loads((state_dir / STATE_FILE).read_text())
    assert doc["format"] == "ladpipe-accepted" and doc["artifacts"]["assist-policy"]["version"] == "0.3.0"
    assert [p.name for p in state_dir.iterdir() if p.name.startswith(".")] == []  # no temporary left
    for junk in (b"{not json", b'{"format": "other", "artifacts": {}}', b"\xff",
                 b'{"format": "ladpipe-accepted", "artifacts": {"assist-policy": {"version": "latest"}}}'):
        (state_dir / STATE_FILE).write_bytes(junk)
        code, _, err = _cli(["verify", str(signed), "--trust", str(store)], capsys)
        _one_error(code, err, str(state_dir / STATE_FILE), "delete it")
    (state_dir / STATE_FILE).unlink()
    older = _release(policy_dir, tmp_path / "older", "0.2.0", key)
    AssistPolicy.load(signed, trust=store)
    done = subprocess.run(  # a process the chair starts finds the same record through the environment
        [sys.executable, "-m", "ladpipe.cli", "verify", str(older), "--trust", str(store)],
        capture_output=True, text=True, check=False, timeout=120,
    )
    _one_error(done.returncode, done.stderr.strip(), "older than 0.3.0", str(state_dir))
    blocked = tmp_path / "blocked"
    (blocked / f"{STATE_FILE}.lock").mkdir(parents=True)  # the lock cannot be taken: nothing can be recorded
    monkeypatch.setenv(STATE_ENV, str(blocked))
    code, _, err = _cli(["verify", str(signed), "--trust", str(store)], capsys)
    _one_error(code, err, "cannot record the accepted version", STATE_ENV)
    monkeypatch.setenv(STATE_ENV, str(tmp_path / "a-file"))
    (tmp_path / "a-file").write_text("")
    code, _, err = _cli(["verify", str(signed), "--trust", str(store)], capsys)
    _one_error(code, err, "cannot read the accepted versions (Not a directory)", STATE_ENV)


# --- the trust store --------------------------------------------------------------------------------------


def _rsa_pub(path: Path) -> Path:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import rsa

    private = rsa.generate_private_key(public_exponent=65537, key_size=1024)
    path.write_bytes(private.public_key().public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    ))
    return path


def test_junk_and_rsa_keys_are_skipped_with_a_warning_each(
    policy_dir: Path, lab: tuple[Path, Path], capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    """Issue 28: one junk or RSA .pub in the trust folder made the chair refuse every artifact."""
    key, store = lab
    sign_artifact(policy_dir, key)
    (store / "junk.pub").write_bytes(b"not a key\n")
    (store / "empty.pub").write_bytes(b"")
    _rsa_pub(store / "rsa.pub")
    (store / "private.pub").write_bytes(key.read_bytes())  # the lab's private key, misnamed
    (store / "folder.pub").mkdir()
    os.mkfifo(store / "fifo.pub")  # never opened for a blocking read
    (store / "README").write_text("only *.pub files are keys\n")  # not a candidate: no warning
    tally["cases tried"] += 1
    code, out, err = _cli(["verify", str(policy_dir), "--trust", str(store)], capsys)
    assert code == 0 and out.startswith("ok: assist-policy")
    skipped = {"junk.pub", "empty.pub", "rsa.pub", "private.pub", "folder.pub", "fifo.pub"}
    lines = err.splitlines()
    assert len(lines) == len(skipped) and all(line.startswith("warning: ") for line in lines), err
    assert {Path(line.split(": ")[1]).name for line in lines} == skipped
    assert "not an ed25519 key (RSAPublicKey)" in next(line for line in lines if "rsa.pub" in line)
    assert "not a PEM public key" in next(line for line in lines if "private.pub" in line)
    tally["clean errors"] += 1


def test_a_linked_key_is_not_followed_out_of_the_store(
    policy_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
    tally: Counter[str],
) -> None:
    """A link in the trust folder may point anywhere: it is skipped, so only files in the folder are keys."""
    outsider = tmp_path / "elsewhere" / "outsider.key"
    outsider.parent.mkdir()
    generate_keypair(outsider)
    sign_artifact(policy_dir, outsider)
    store = tmp_path / "trusted"
    store.mkdir()
    (store / "outsider.pub").symlink_to(outsider.with_name("outsider.key.pub"))
    monkeypatch.setenv(TRUST_ENV, str(store))
    tally["cases tried"] += 1
    code, _, err = _cli(["verify", str(policy_dir)], capsys)
    *warnings, error = err.splitlines()
    assert warnings == [f"warning: {store / 'outsider.pub'}: skipped, it is a link, not a key file "
                        "(the trust store takes ed25519 KEY.pub files)"]
    _one_error(code, error, "holds no public key")
    lab_pub = generate_keypair(tmp_path / "lab.key")
    shutil.copy(lab_pub, store / "lab.pub")
    code, _, err = _cli(["verify", str(policy_dir)], capsys)
    _one_error(code, err.splitlines()[-1], "bad signature")  # the outsider's key is not trusted
    tally["clean errors"] += 2
    sign_artifact(policy_dir, tmp_path / "lab.key")
    code, out, _ = _cli(["verify", str(policy_dir)], capsys)
    assert code == 0 and out.startswith("ok: ")


def test_an_rsa_key_passed_alone_is_one_line(
    policy_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], tally: Counter[str]
) -> None:
    rsa = _rsa_pub(tmp_path / "rsa.pub")
    tally["cases tried"] += 2
    for option in ("--key", "--trust"):
        code, _, err = _cli(["verify", str(policy_dir), option, str(rsa)], capsys)
        _one_error(code, err, str(rsa), "not an ed25519 key")
        tally["clean errors"] += 1


def test_allow_unsigned_never_switches_configured_keys_off(
    policy_dir: Path, lab: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Issue 28: --allow-unsigned silently overrode $LADPIPE_TRUSTED_KEYS. Now a signed artifact is still
    checked against the store (bad signatures and rollbacks refused) and an unsigned one says so on stderr."""
    key, store = lab
    monkeypatch.setenv(TRUST_ENV, str(store))
    unsigned = _release(policy_dir, tmp_path / "unsigned", "0.1.0", None)
    code, out, err = _cli(["verify", str(unsigned), "--allow-unsigned", "--json"], capsys)
    assert code == 0 and json.loads(out)["signature_checked"] is False
    assert err == (f"warning: {unsigned}: not signed, loaded anyway (--allow-unsigned) although the trust store "
                   f"{store} is configured")
    code, _, err = _cli(["verify", str(unsigned)], capsys)
    _one_error(code, err, "the artifact is not signed")

    generate_keypair(tmp_path / "other.key")
    forged = _release(policy_dir, tmp_path / "forged", "0.5.0", tmp_path / "other.key")
    code, _, err = _cli(["verify", str(forged), "--allow-unsigned"], capsys)
    _one_error(code, err, "bad signature")
    code, _, err = _cli(["replay", str(forged), str(tmp_path / "any.mcap"), "--allow-unsigned"], capsys)
    _one_error(code, err, "bad signature")
    with pytest.raises(VerificationError, match="bad signature"):
        AssistPolicy.load(forged, allow_unsigned=True)

    new = _release(policy_dir, tmp_path / "new", "0.2.0", key)
    old = _release(policy_dir, tmp_path / "old", "0.1.1", key)
    code, out, _ = _cli(["verify", str(new), "--allow-unsigned", "--json"], capsys)
    assert code == 0 and json.loads(out)["signature_checked"] is True  # a trusted load, recorded
    code, _, err = _cli(["verify", str(old), "--allow-unsigned"], capsys)
    _one_error(code, err, "older than 0.2.0")

    monkeypatch.setenv(TRUST_ENV, "")  # no store configured: unsigned is allowed quietly, as in the lab
    code, out, err = _cli(["verify", str(unsigned), "--allow-unsigned"], capsys)
    assert code == 0 and err == ""



def test_a_version_that_is_not_semver_is_one_line(
    policy_dir: Path, lab: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The schema's pattern lets a trailing newline through (Python's ``$``); ordering it must not crash."""
    key, store = lab
    odd = _release(policy_dir, tmp_path / "odd", "0.1.0\n", key)
    code, _, err = _cli(["verify", str(odd), "--trust", str(store)], capsys)
    _one_error(code, err, "is not a semantic version")


def test_the_lab_export_is_not_a_chair_load(
    problem: dict[str, Any], lab: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Exporting where a trust store is configured: the fresh, unsigned folder is checked and loaded without
    a warning and without touching the accepted versions (it is not the chair accepting anything)."""
    from sklearn.linear_model import Ridge

    from ladpipe.artifacts.example import example_meta
    from ladpipe.artifacts.export import export_policy

    monkeypatch.setenv(TRUST_ENV, str(lab[1]))
    model = Ridge(alpha=1.0).fit(problem["X"], problem["y"][:, 0])
    out = export_policy(model, tmp_path / "fresh", meta=example_meta("Raw", "Ridge", 200), probe=problem["X"][:8])
    assert (out / "manifest.json").is_file()
    assert capsys.readouterr().err == ""
    assert not state_path().exists()
