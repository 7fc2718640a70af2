"""params.yaml, read one way: every section typed and validated, every problem one UsageError line."""

from __future__ import annotations

from pathlib import Path

import pytest

from ladpipe.errors import UsageError
from ladpipe.learn.config import SweepParams, sweep_params
from ladpipe.params import (
    DEFAULT_MAX_STD_SHARE,
    DEFAULT_PROTOCOL,
    ClusterParams,
    ReleaseParams,
    ReportParams,
    load_params,
)

ROOT = Path(__file__).resolve().parents[1]


def test_no_file_means_every_default(tmp_path: Path) -> None:
    for params in (load_params(tmp_path / "absent.yaml"), load_params(None)):
        assert params.protocol == DEFAULT_PROTOCOL and sweep_params(params) == SweepParams()
        assert params.cluster == ClusterParams() and params.release == ReleaseParams()
        assert params.report == ReportParams() and params.policy.max_std_share == DEFAULT_MAX_STD_SHARE


def test_the_project_params_yaml_reads_whole() -> None:
    params = load_params(ROOT / "params.yaml")
    assert params.protocol == "generalisation-2019" and params.cluster.executor == "local"
    assert params.policy.name == "assist-policy" and params.policy.reducer is None
    assert params.release.key is None and sweep_params(params).folds == "block"


def test_each_section_is_typed(tmp_path: Path) -> None:
    path = tmp_path / "params.yaml"
    path.write_text("protocol: pipelines/my-lab.yaml\ncluster: {executor: dask, scheduler: tcp://h:8786}\n"
                    "release: {key: ~/lab.key}\nreport: {sweep: elsewhere/sweep}\n"
                    "policy: {reducer: PCA90, model: Ridge, max_std_share: null}\n")
    params = load_params(path)
    assert params.protocol == "pipelines/my-lab.yaml"
    assert params.cluster == ClusterParams("dask", "tcp://h:8786")
    assert params.release.key == Path("~/lab.key").expanduser()
    assert params.report.sweep == Path("elsewhere/sweep") and params.report.dataset == ReportParams().dataset
    assert (params.policy.reducer, params.policy.model, params.policy.max_std_share) == ("PCA90", "Ridge", None)


@pytest.mark.parametrize(("text", "section", "expected"), [
    ("- a list\n", None, "params.yaml must be a mapping of sections"),
    ("protocol: 5\n", "protocol", "'protocol' must be a protocol name or file, got 5"),
    ("policy: [x]\n", "policy", "'policy' must be a mapping"),
    ("policy: {protocol: one-shot-2016}\n", "policy", "unknown key policy.protocol"),
    ("policy: {reducer: 3, hyper: 1}\n", "policy", "policy.reducer must be a name or null, got 3; policy.hyper"),
    ("cluster: {executor: ray}\n", "cluster", "unknown cluster.executor 'ray'"),
    ("cluster: {scheduler: 8786}\n", "cluster", "cluster.scheduler must be an address or null, got 8786"),
    ("release: {key: 1, user: me}\n", "release", "unknown key release.user"),
    ("report: {sweep: 3, plots: x}\n", "report", "unknown key report.plots"),
    ("sweep: {trials: many}\n", "sweep", "sweep.trials must be a int"),
])
def test_a_bad_section_is_one_line_naming_the_file(tmp_path: Path, text: str, section: str | None,
                                                   expected: str) -> None:
    path = tmp_path / "params.yaml"
    path.write_text(text)
    with pytest.raises(UsageError) as err:
        params = load_params(path)
        _ = sweep_params(params) if section == "sweep" else getattr(params, section or "doc")
    line = str(err.value)
    assert line.startswith(f"{path}: ") and expected in line and "\n" not in line, line


def test_a_bad_section_stops_only_the_stage_that_reads_it(tmp_path: Path) -> None:
    path = tmp_path / "params.yaml"
    path.write_text("sweep: {trials: many}\nrelease: {key: /keys/lab.key}\n")
    assert load_params(path).release.key == Path("/keys/lab.key")
