"""The Python API: each stage function takes ``str`` or ``Path`` and shows a three-line use in its docstring."""

from __future__ import annotations

import inspect
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from ladpipe.artifacts import sign_artifact, train_and_export
from ladpipe.dataset import build_dataset, load_dataset
from ladpipe.ingest import ingest_inputs, inspect_log
from ladpipe.learn import run_sweep
from ladpipe.replay import replay_log
from ladpipe.report import build_report
from ladpipe.runtime import verify_artifact
from ladpipe.sessions import read_sessions
from ladpipe.sim import simulate_experiment
from ladpipe.sync import sync_all
from tests.helpers.pipeline import write_a_b_protocol

STAGES: list[Callable[..., Any]] = [
    simulate_experiment, inspect_log, ingest_inputs, read_sessions, sync_all, build_dataset, load_dataset,
    run_sweep, train_and_export, sign_artifact, verify_artifact, replay_log, build_report,
]


@pytest.mark.parametrize("func", STAGES, ids=lambda f: f.__name__)
def test_docstring_shows_a_three_line_use(func: Callable[..., Any]) -> None:
    doc = func.__doc__ or ""
    match = re.search(r"::\n\n((?: +\S.*\n?)+)", doc)
    assert match, f"{func.__name__}: no example block"
    lines = match.group(1).rstrip("\n").splitlines()
    assert len(lines) == 3 and f"import {func.__name__}" in lines[0] and func.__name__ in lines[1], lines


@pytest.mark.parametrize("func", STAGES, ids=lambda f: f.__name__)
def test_path_arguments_take_str_or_path(func: Callable[..., Any]) -> None:
    paths = {n: str(p.annotation) for n, p in inspect.signature(func).parameters.items() if "Path" in str(p.annotation)}
    assert paths, func.__name__
    assert all("str | Path" in a for a in paths.values()), paths


def test_stages_run_on_plain_strings(tmp_path: Path) -> None:
    root = str(tmp_path)
    manifest = simulate_experiment(f"{root}/raw", minutes=0.3, seed=3, plots=False, sessions=["train-A", "train-B"])
    [first] = [s for s in read_sessions(str(manifest)) if s.id == "train-A"]
    assert inspect_log(str(first.log))["messages"] > 0
    results = ingest_inputs([str(manifest)], f"{root}/ingested")
    assert {r.session for r in results} == {"train-A", "train-B"} and all(r.complete for r in results)
    proto = str(write_a_b_protocol(tmp_path))
    synced = sync_all(f"{root}/ingested", f"{root}/synced", proto)
    assert len(synced) == 2
    folder = build_dataset(f"{root}/synced", f"{root}/dataset", proto, help_weight=2.0)
    ds = load_dataset(str(folder))
    assert ds.X.shape[0] > 0 and set(ds.course.tolist()) == {"A", "B"}
