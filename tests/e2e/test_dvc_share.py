"""What a lab shares through DVC: experiments compared against the committed baseline (`dvc exp run -S`,
`dvc exp show`, `dvc metrics diff`), and a release (`ladpipe release`) that ships the signed policy to a DVC
remote, where `dvc artifacts get --rev vX.Y.Z` fetches it and `ladpipe verify --key` checks the signature."""

from __future__ import annotations

import json
import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from ladpipe.artifacts.signing import generate_keypair
from tests.helpers.repro import repro_clone, run_ok, tool_env

pytestmark = pytest.mark.slow

#: The smallest pipeline that still has a baseline to compare with: one reducer, two models.
TINY = {
    "simulate": {"minutes": 0.5},
    "closed_loop": {"repeats": 1},
    "sweep": {"reducers": ["SubSamp16"], "models": ["Ridge", "GP-SE"], "trials": 3, "seconds": 4.0,
              "bootstrap": 50, "loco": False},
}
GIT_ID = {"GIT_AUTHOR_NAME": "ci", "GIT_AUTHOR_EMAIL": "ci@localhost", "GIT_COMMITTER_NAME": "ci",
          "GIT_COMMITTER_EMAIL": "ci@localhost"}


@pytest.fixture(autouse=True)
def _git_identity(monkeypatch: pytest.MonkeyPatch) -> None:
    for k, v in GIT_ID.items():
        monkeypatch.setenv(k, v)


@pytest.fixture(scope="module")
def baseline(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A repository after `dvc repro` with everything committed, as a lab's main branch is."""
    work, _ = repro_clone(tmp_path_factory.mktemp("baseline"), TINY)
    run_ok(["git", "add", "-A"], work)
    run_ok(["git", "-c", "user.name=ci", "-c", "user.email=ci@localhost", "commit", "-qm", "baseline"], work)
    return work


def _git(work: Path, *args: str) -> str:
    return run_ok(["git", *args], work).stdout.strip()


def test_metrics_and_plots_are_committed(baseline: Path) -> None:
    tracked = set(_git(baseline, "ls-files").splitlines())
    assert {"reports/sweep/metrics.json", "reports/report.json", "dvc.lock"} <= tracked
    assert not any(p.startswith(("data/raw/", "models/assist-policy/")) for p in tracked)  # DVC's outputs stay out
    plots = json.loads(run_ok(["dvc", "plots", "show", "--json"], baseline).stdout)["data"]
    assert set(plots) == {"reports/site/plots/track_track1.json", "reports/site/plots/track_track2.json"}
    for (plot,) in plots.values():
        spec = plot["content"]
        assert spec["encoding"]["x"]["title"] == "time since the track's first tick (s)"
        assert spec["layer"][0]["encoding"]["y"]["title"] == "assistance, angular velocity (rad/s)"


def test_experiment_compares_with_the_baseline(baseline: Path, tmp_path: Path) -> None:
    work = tmp_path / "exp"
    run_ok(["git", "clone", "-q", str(baseline), str(work)], tmp_path)
    run_ok(["dvc", "cache", "dir", "--local", str(baseline / ".dvc" / "cache")], work)
    run_ok(["dvc", "checkout"], work)
    run_ok(["dvc", "exp", "run", "-S", "sweep.models=[Ridge]", "-n", "ridge-only"], work)
    shown = json.loads(run_ok(["dvc", "exp", "show", "--json"], work).stdout)
    rows = {(r.get("name") or r["rev"]): r for r in _exp_rows(shown)}
    assert "ridge-only" in rows, list(rows)
    base_metrics = _metrics(rows["main" if "main" in rows else "master"])
    exp_metrics = _metrics(rows["ridge-only"])
    assert base_metrics["reports/sweep/metrics.json"]["cells"] == 2
    assert exp_metrics["reports/sweep/metrics.json"]["cells"] == 1
    assert exp_metrics["reports/sweep/metrics.json"]["selected"]["model"] == "Ridge"
    diff = json.loads(run_ok(["dvc", "metrics", "diff", "--json"], work).stdout)  # HEAD against the workspace
    assert diff["reports/sweep/metrics.json"]["cells"] == {"old": 2, "new": 1, "diff": -1}
    table = run_ok(["dvc", "exp", "show", "--no-pager", "--md"], work).stdout
    assert "ridge-only" in table and "!" not in table.split("\n", 2)[2]  # no metric column fails to load


def _exp_rows(shown: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """`dvc exp show --json`'s baseline rows and the experiments under them."""
    out = []
    for row in shown:
        out.append(row)
        for exp in row.get("experiments") or []:
            out.extend(exp.get("revs") or [])
    return out


def _metrics(row: dict[str, Any]) -> dict[str, Any]:
    data = row["data"]
    assert not data.get("error"), data
    return {path: m["data"] for path, m in data["metrics"].items()}


@pytest.fixture(params=["folder", "s3"])
def remote(request: pytest.FixtureRequest, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[list[str]]:
    """A loopback DVC remote: a local folder, or an S3 bucket on moto's server bound to 127.0.0.1; yields the
    `dvc remote` commands that configure it."""
    if request.param == "folder":
        yield [f"add -d lab {tmp_path / 'dvc-remote'}"]
        return
    boto3 = pytest.importorskip("boto3", reason="the S3 remote needs the dev extra (dvc-s3, moto[server])")
    server_module = pytest.importorskip("moto.server", reason="the S3 remote needs the dev extra (moto[server])")
    pytest.importorskip("dvc_s3", reason="the S3 remote needs the dev extra (dvc-s3)")
    with socket.socket() as probe:  # a free loopback port
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = server_module.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    for k, v in {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                 "AWS_DEFAULT_REGION": "us-east-1"}.items():
        monkeypatch.setenv(k, v)
    url = f"http://127.0.0.1:{port}"
    boto3.client("s3", endpoint_url=url, region_name="us-east-1").create_bucket(Bucket="lab-policies")
    try:
        yield ["add -d lab s3://lab-policies/dvc", f"modify lab endpointurl {url}"]
    finally:
        server.stop()


def test_release_ships_the_signed_policy(baseline: Path, tmp_path: Path, remote: list[str]) -> None:
    lab = tmp_path / "lab"
    origin = tmp_path / "origin.git"  # the lab's git server
    run_ok(["git", "clone", "-q", str(baseline), str(lab)], tmp_path)
    run_ok(["git", "clone", "-q", "--bare", str(baseline), str(origin)], tmp_path)
    run_ok(["git", "remote", "set-url", "origin", str(origin)], lab)
    run_ok(["dvc", "cache", "dir", "--local", str(baseline / ".dvc" / "cache")], lab)
    run_ok(["dvc", "checkout"], lab)
    for command in remote:
        run_ok(["dvc", "remote", *command.split()], lab)
    run_ok(["git", "commit", "-qam", "the lab's DVC remote"], lab)
    key = tmp_path / "keys" / "lab.key"  # outside the repository
    public = generate_keypair(key)

    inside = lab / "lab.key"
    inside.write_bytes(key.read_bytes())
    refused = subprocess.run(["ladpipe", "release", "--key", str(inside)], cwd=lab, env=tool_env(),
                             capture_output=True, text=True, check=False)
    assert refused.returncode == 1 and "inside the repository" in refused.stderr, refused.stderr
    assert _git(lab, "status", "--porcelain") == ""  # *.key is ignored, so it could never be committed
    inside.unlink()

    env = {**tool_env(), "LADPIPE_SIGNING_KEY": str(key)}
    done = subprocess.run(["ladpipe", "release", "--git-remote", "origin"], cwd=lab, env=env,
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert "released assist-policy@v0.1.0" in done.stdout
    assert _git(lab, "cat-file", "-t", "assist-policy@v0.1.0") == "tag"  # annotated: DVC sees it
    assert _git(lab, "status", "--porcelain") == ""
    assert json.loads(run_ok(["dvc", "status", "--json"], lab).stdout or "{}") == {}  # the lock has the signed bytes
    assert "manifest.json.sig" in run_ok(["dvc", "ls", ".", "models/assist-policy", "--rev", "assist-policy@v0.1.0"],
                                         lab).stdout

    # the wheelchair: the README's command against the lab's git server, a fresh cache, the DVC remote
    chair = tmp_path / "chair"
    chair.mkdir()
    run_ok(["dvc", "artifacts", "get", str(origin), "assist-policy", "--rev", "v0.1.0", "-o", "assist-policy"],
           chair)
    got = chair / "assist-policy"
    assert (got / "manifest.json.sig").read_bytes() == (lab / "models/assist-policy/manifest.json.sig").read_bytes()
    out = run_ok(["ladpipe", "verify", str(got), "--key", str(public)], chair).stdout
    assert out.startswith("ok: assist-policy 0.1.0")
    other = generate_keypair(tmp_path / "keys" / "other.key")
    wrong = subprocess.run(["ladpipe", "verify", str(got), "--key", str(other)], env=tool_env(), capture_output=True,
                           text=True, check=False)
    assert wrong.returncode == 1, wrong.stdout  # the signature really is checked

    again = subprocess.run(["ladpipe", "release"], cwd=lab, env=env, capture_output=True, text=True, check=False)
    assert again.returncode == 1 and "already tagged" in again.stderr
