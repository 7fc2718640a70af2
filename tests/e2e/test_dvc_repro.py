"""`dvc repro` from a clean copy of the repository: every stage runs, every output matches its schema, a second
run does nothing, a model parameter reruns only what depends on it, and the report renders in a real browser."""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import time
from pathlib import Path

import jsonschema
import pyarrow.parquet as pq
import pytest
import yaml

from ladpipe.ingest.arrowtypes import schema_json
from tests.helpers.paths import REPO
from tests.helpers.repro import STAGES, repro_clone, run_ok

SCHEMAS = REPO / "schemas"
ARTIFACTS = REPO / "tests" / "artifacts"  # kept by CI as test artifacts (git-ignored)
SMALL = {
    "simulate": {"minutes": 0.5},
    "closed_loop": {"repeats": 1},
    # the paper's best family and the baseline cell (GP-SE on SubSamp16) with a cheap linear model
    "sweep": {"reducers": ["SubSamp16", "PCA90"], "models": ["Ridge", "GP-SE"], "trials": 3, "seconds": 4.0,
              "bootstrap": 50},
}

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A fresh git repository holding the working tree's files, with small params, after one `dvc repro`."""
    return repro_clone(tmp_path_factory.mktemp("clone"), SMALL)


def test_every_stage_ran(clone: tuple[Path, str]) -> None:
    work, log = clone
    for stage in STAGES:
        assert f"Running stage '{stage}'" in log
    lock = yaml.safe_load((work / "dvc.lock").read_text())
    assert set(lock["stages"]) == set(STAGES)


def test_git_sees_only_the_lock_and_metrics(clone: tuple[Path, str]) -> None:
    """After `dvc repro`, `git add -A` may take dvc.lock and the cache: false metrics, nothing else (no cache)."""
    work, _ = clone
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=work,
                            capture_output=True, text=True, check=True).stdout
    changed = sorted(line[3:] for line in status.splitlines())
    assert changed == ["dvc.lock", "reports/report.json", "reports/sweep/metrics.json"], changed


def _columns_match(parquet: Path, schema_file: Path) -> None:
    expected = json.loads(schema_file.read_text())["columns"]
    # Parquet names a list's child "element" on the way back; Arrow writes "item": the same type
    text = json.dumps(schema_json(pq.read_schema(parquet), msgtype="", version=0)["columns"])
    actual = json.loads(text.replace("<element: ", "<item: "))
    assert [c["name"] for c in actual] == [c["name"] for c in expected], parquet
    assert actual == expected, f"{parquet} does not match {schema_file.name}"


def test_outputs_match_their_schemas(clone: tuple[Path, str]) -> None:
    work, _ = clone
    jsonschema.validate(yaml.safe_load((work / "data/raw/sessions.yaml").read_text()),
                        json.loads((SCHEMAS / "sessions.schema.json").read_text()))
    checked = 0
    for ingest_json in sorted((work / "data/ingested").glob("*/ingest.json")):
        info = json.loads(ingest_json.read_text())
        for topic in info["topics"].values():
            schema = SCHEMAS / "raw" / f"{topic['type'].replace('/', '__')}.json"
            if schema.exists():
                _columns_match(ingest_json.parent / topic["file"], schema)
                checked += 1
    assert checked >= 7 * 8
    synced = sorted((work / "data/synced").glob("*.parquet"))
    assert synced
    for path in synced:
        _columns_match(path, SCHEMAS / "synced.schema.json")
        jsonschema.validate(json.loads(path.with_suffix(".sync.json").read_text()),
                            json.loads((SCHEMAS / "synced-diagnostics.schema.json").read_text()))
    jsonschema.validate(json.loads((work / "data/dataset/info.json").read_text()),
                        json.loads((SCHEMAS / "dataset.schema.json").read_text()))
    jsonschema.validate(json.loads((work / "models/assist-policy/manifest.json").read_text()),
                        json.loads((SCHEMAS / "artifact-manifest.schema.json").read_text()))
    jsonschema.validate(json.loads((work / "reports/sweep/metrics.json").read_text()),
                        json.loads((SCHEMAS / "sweep-metrics.schema.json").read_text()))
    table = json.loads((work / "reports/sweep/table.json").read_text())
    assert {r["cell"] for r in table["rows"]} == {f"{r}__{m}" for r in SMALL["sweep"]["reducers"]
                                                  for m in SMALL["sweep"]["models"]}
    assert all(r["status"] == "ok" for r in table["rows"])
    capped = table["meta"]["metrics"]["cells_time_capped"]
    assert capped == sum(1 for r in table["rows"] if r["time_capped"])
    html = (work / "reports/site/report.html").read_text()
    assert ("every result is reproducible" in html) == (capped == 0)
    report = json.loads((work / "reports/report.json").read_text())
    metrics = table["meta"]["metrics"]
    by_cv = min(table["rows"], key=lambda r: r["cv_rmse"])["cell"]
    assert report["selected_cell"] == metrics["selected"]["cell"] == by_cv  # chosen on the training courses
    manifest = json.loads((work / "models/assist-policy/manifest.json").read_text())
    assert manifest["pipeline"]["model"]["cell"] == by_cv and "cv_rmse" in manifest["pipeline"]["model"]["chosen_by"]
    assert report["baseline_cell"] == "SubSamp16__GP-SE"
    assert "completion_improvement_policy_track1" in report  # Table II's machine-help column


def test_table2_comes_from_the_logs_not_the_simulators_keys(clone: tuple[Path, str], tmp_path: Path) -> None:
    """The closed loop's trials measured from their logs: within a tick of the simulator's completion times,
    and the same Table II from a manifest without a single ``sim:`` key."""
    from ladpipe.report import build_report
    from ladpipe.report.inputs import ReportInputs

    work, _ = clone
    report = json.loads((work / "reports/report.json").read_text())
    assert report["completion_vs_sim_max_abs_diff_s"] <= 0.25  # one tick of the 4 Hz grid
    doc = yaml.safe_load((work / "data/closed_loop/sessions.yaml").read_text())
    for entry in doc["sessions"]:
        del entry["sim"]
        entry["log"] = str(work / "data/closed_loop" / entry["log"])
    stripped = tmp_path / "sessions.yaml"
    stripped.write_text(yaml.safe_dump(doc, sort_keys=False))
    defaults = ReportInputs()
    inputs = ReportInputs(**{name: work / getattr(defaults, name) for name in defaults.__dataclass_fields__})
    build_report(tmp_path / "site", inputs=dataclasses.replace(inputs, closed_loop=stripped))
    again = json.loads((tmp_path / "site" / "report.json").read_text())
    keys = sorted(k for k in report if k.startswith("completion_improvement_"))
    assert keys and keys == sorted(k for k in again if k.startswith("completion_improvement_"))
    for key in keys:
        assert abs(report[key] - again[key]) <= 0.01, key
    assert "completion_vs_sim_max_abs_diff_s" not in again


def test_policy_verifies_and_replays(clone: tuple[Path, str]) -> None:
    work, _ = clone
    run_ok(["ladpipe", "verify", "models/assist-policy", "--allow-unsigned"], work)
    sweep = json.loads((work / "reports/sweep/metrics.json").read_text())["selected"]["test_rmse_by_session"]
    sse = n = 0.0
    for session in sorted(sweep):
        out = run_ok(["ladpipe", "replay", "models/assist-policy", f"data/raw/{session}.mcap", "--json",
                      "--allow-unsigned"], work)
        result = json.loads(out.stdout)
        assert result["ticks"] > 100 and result["reference"]["demonstrator"] == "D1"
        chair = result["rmse"]["assist_ang"]
        assert chair["n_exact"] > 0.3 * chair["n_model"]
        sse += chair["exact"] ** 2 * chair["n_exact"]
        n += chair["n_exact"]
    # the chair scores the shipped policy on the test course as the sweep scored it, pooled over its sessions
    lab = json.loads((work / "reports/sweep/metrics.json").read_text())["selected"]["test_rmse"]
    assert (sse / n) ** 0.5 == pytest.approx(lab, rel=0.10)


def test_second_repro_does_nothing(clone: tuple[Path, str]) -> None:
    work, _ = clone
    t0 = time.perf_counter()
    log = run_ok(["dvc", "repro"], work)
    assert "Running stage" not in log.stdout
    assert time.perf_counter() - t0 < 60


def test_model_parameter_reruns_only_dependents(clone: tuple[Path, str]) -> None:
    work, _ = clone
    run_ok(["dvc", "repro"], work)  # order-independent: start from an up-to-date workspace
    params = yaml.safe_load((work / "params.yaml").read_text())
    params["policy"]["model"] = "Ridge"
    params["policy"]["reducer"] = "PCA90"
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    log = run_ok(["dvc", "repro"], work).stdout
    ran = {s for s in STAGES if f"Running stage '{s}'" in log}
    assert ran == {"policy", "closed_loop", "report"}, log
    manifest = json.loads((work / "models/assist-policy/manifest.json").read_text())
    assert manifest["pipeline"]["model"]["class"] == "Ridge"


def test_report_renders_in_chromium(clone: tuple[Path, str], tmp_path: Path) -> None:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("chromium is not installed (.ci/run installs Debian's package)")
    work, _ = clone
    page = tmp_path / "page.html"
    html = (work / "reports/site/report.html").read_text()
    probe = ("<script>window.addEventListener('load',()=>{const i=[...document.images];"
             "document.title='images '+i.length+' loaded '+i.filter(x=>x.complete&&x.naturalWidth>0).length+"
             "' tables '+document.querySelectorAll('table').length;});</script>")
    page.write_text(html.replace("</body>", probe + "</body>"))
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000"]
    dom = subprocess.run([browser, *flags, "--dump-dom", page.as_uri()], capture_output=True, text=True,
                         timeout=120, check=False).stdout
    title = dom.split("<title>")[1].split("</title>")[0]
    words = title.split()
    assert words[0] == "images" and int(words[1]) >= 4 and words[1] == words[3] and int(words[5]) >= 3, title
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    shot = ARTIFACTS / "report.png"
    subprocess.run([browser, *flags, "--window-size=1200,2400", f"--screenshot={shot}",
                    (work / "reports/site/report.html").as_uri()], capture_output=True, timeout=120, check=False)
    assert shot.exists() and shot.stat().st_size > 10_000
