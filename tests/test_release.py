"""The README's release steps in a small DVC repository: ``ladpipe keygen`` touches no artifact, ``ladpipe
release`` signs and records the policy, and a policy signed by hand (``ladpipe sign`` in place) is refused with
the ``dvc checkout --force`` that undoes it rather than the ``dvc repro`` that would retrain; plus the status
reading behind that refusal, on the answers ``dvc status --json`` gives."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ladpipe.artifacts.release import hand_changed, stale_error
from ladpipe.cli import main

POLICY = "models/assist-policy"
#: A two-stage pipeline shaped like ladpipe's: the policy stage writes the artifact, a later stage reads it.
DVC_YAML = f"""stages:
  policy:
    cmd: {Path(sys.executable).name} -c "import shutil; shutil.copytree('trained', '{POLICY}')"
    deps: [trained]
    outs: [{POLICY}]
  report:
    cmd: {Path(sys.executable).name} -c "import shutil; shutil.copy('{POLICY}/manifest.json', 'report.json')"
    deps: [{POLICY}]
    outs: [report.json]
"""
GIT_ID = {"GIT_AUTHOR_NAME": "ci", "GIT_AUTHOR_EMAIL": "ci@localhost", "GIT_COMMITTER_NAME": "ci",
          "GIT_COMMITTER_EMAIL": "ci@localhost"}


def _env() -> dict[str, str]:
    return {**os.environ, **GIT_ID, "DVC_NO_ANALYTICS": "1",
            "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}


def _run(cmd: list[str], cwd: Path) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, check=False, timeout=300)
    assert proc.returncode == 0, f"{' '.join(cmd)}:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    return proc.stdout


def _dvc(cwd: Path, *args: str) -> str:
    return _run([sys.executable, "-m", "dvc", *args], cwd)


def _status(lab: Path) -> dict[str, object]:
    return dict(json.loads(_dvc(lab, "status", "--json") or "{}"))


@pytest.fixture
def lab(built_policy: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A lab repository after ``dvc repro`` with everything committed; the working directory for the CLI."""
    for k, v in GIT_ID.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    repo = tmp_path / "lab"
    repo.mkdir()
    _run(["git", "init", "-q"], repo)
    _dvc(repo, "init", "-q")
    shutil.copytree(built_policy, repo / "trained")
    (repo / "dvc.yaml").write_text(DVC_YAML, encoding="utf-8")
    _dvc(repo, "repro", "-q")
    _run(["git", "add", "-A"], repo)
    _run(["git", "commit", "-qm", "baseline"], repo)
    monkeypatch.chdir(repo)
    return repo


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as done:
        main(argv)
    out = capsys.readouterr()
    return int(done.value.code or 0), out.out, out.err.strip()


def test_readme_release_steps(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """keygen, then release, as the README says: the key is made without touching the repository, and the
    release leaves every stage up to date with the signed bytes in dvc.lock."""
    key = tmp_path / "keys" / "lab.key"
    code, out, err = _cli(["keygen", str(key)], capsys)
    assert code == 0, err
    assert key.is_file() and key.with_name("lab.key.pub").is_file()
    assert _run(["git", "status", "--porcelain"], lab) == "" and _status(lab) == {}
    code, out, err = _cli(["release", "--key", str(key), "--no-push"], capsys)
    assert code == 0, err
    assert "released assist-policy@v0.1.0" in out
    assert _status(lab) == {} and _run(["git", "status", "--porcelain"], lab) == ""
    assert (lab / POLICY / "manifest.json.sig").is_file()
    code, out, err = _cli(["verify", POLICY, "--key", str(key.with_name("lab.key.pub"))], capsys)
    assert code == 0 and out.startswith("ok: assist-policy 0.1.0"), err


def test_policy_signed_by_hand_is_refused_with_dvc_checkout(
    lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The old README's trap: signing the DVC-tracked policy in place leaves its stage and the one after it
    out of date. Release refuses before changing anything, naming `dvc checkout --force models/assist-policy`
    (not `dvc repro`, which would retrain); after that checkout it releases."""
    key = tmp_path / "lab.key"
    assert _cli(["keygen", str(key)], capsys)[0] == 0
    assert _cli(["sign", POLICY, "--key", str(key)], capsys)[0] == 0
    assert set(_status(lab)) == {"policy", "report"}
    code, _, err = _cli(["release", "--key", str(key), "--no-push"], capsys)
    assert code == 1 and err.startswith("error: ") and "\n" not in err
    assert "stages not up to date: policy, report" in err and f"{POLICY} was changed by hand" in err
    assert (f"(`dvc checkout --force {POLICY}` discards the change and restores what dvc.lock records, then run "
            "`ladpipe release`)") in err
    assert "dvc repro" not in err
    assert _run(["git", "tag", "--list"], lab) == ""  # nothing was tagged or committed
    _dvc(lab, "checkout", "--force", POLICY)
    assert _status(lab) == {} and not (lab / POLICY / "manifest.json.sig").exists()
    code, out, err = _cli(["release", "--key", str(key), "--no-push"], capsys)
    assert code == 0 and "released assist-policy@v0.1.0" in out, err


def test_a_stage_stale_on_its_own_still_says_dvc_repro(
    lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A retrain is due (the policy's input changed): `dvc repro`, also where the policy was signed by hand as
    well, since the retrain replaces it."""
    key = tmp_path / "lab.key"
    assert _cli(["keygen", str(key)], capsys)[0] == 0
    assert _cli(["sign", POLICY, "--key", str(key)], capsys)[0] == 0
    manifest = lab / "trained" / "manifest.json"
    manifest.write_text(manifest.read_text(encoding="utf-8") + "\n", encoding="utf-8")
    _run(["git", "commit", "-qam", "retrain"], lab)
    code, _, err = _cli(["release", "--key", str(key), "--no-push"], capsys)
    assert code == 1 and err.endswith("(run `dvc repro` first)") and "checkout" not in err


#: ``dvc status --json`` (dvc 3) in the small repository above: after `ladpipe sign` in place; after a changed
#: dependency as well; after a changed command; a stage never run.
SIGNED = {"policy": [{"changed outs": {POLICY: "modified"}}], "report": [{"changed deps": {POLICY: "modified"}}]}
RETRAIN = {"policy": [{"changed deps": {"trained": "modified"}}, {"changed outs": {POLICY: "modified"}}],
           "report": [{"changed deps": {POLICY: "modified"}}]}
COMMAND = {"report": ["changed command"]}
NEVER_RUN = {"extra": [{"changed outs": {"extra.txt": "deleted"}}]}


def test_hand_changed_reads_dvc_status() -> None:
    assert hand_changed(SIGNED) == [POLICY]
    assert hand_changed(RETRAIN) == []
    assert hand_changed(COMMAND) == []
    assert hand_changed(NEVER_RUN) == []
    edited = {"report": [{"changed outs": {"report.json": "modified"}}]}
    assert hand_changed(SIGNED | edited) == ["models/assist-policy", "report.json"]


def test_stale_error_names_checkout_then_repro(tmp_path: Path) -> None:
    assert stale_error(RETRAIN, tmp_path).fix == "run `dvc repro` first"
    both = stale_error(SIGNED | {"sweep": [{"changed deps": {"params.yaml": {"sweep.seed": "modified"}}}]},
                       tmp_path)
    checkout = f"`dvc checkout --force {POLICY}` discards the change and restores what dvc.lock records"
    assert both.fix == f"{checkout}, then run `dvc repro` for sweep"
    assert stale_error(SIGNED, tmp_path).fix == f"{checkout}, then run `ladpipe release`"
