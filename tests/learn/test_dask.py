"""The sweep on a Dask LocalCluster of worker processes: same tables as local, dataset sent once, killed workers."""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from ladpipe.dataset.model import Dataset
from ladpipe.errors import UsageError
from ladpipe.learn.config import SweepParams
from ladpipe.learn.sweep import cluster_settings, sweep_dataset
from ladpipe.params import load_params
from tests.helpers.datasets import make_dataset

distributed = pytest.importorskip("distributed")

FAST = SweepParams(trials=3, seconds=30.0, trial_seconds=30.0, bootstrap=50, startup_trials=2,
                   baseline_reducer="SubSamp4", baseline_model="LR")
TIMING = {"seconds_total", "tune_seconds_used"}  # wall-clock columns: the only ones allowed to differ
AMM_WAIT = 2.5
PRELOAD = Path(__file__).resolve().parent / "_dask_preload.py"


@pytest.fixture(scope="module")
def marker(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """Where ``SlowOnce`` (tests/learn/_dask_preload.py) writes the pid of the worker to kill."""
    path = tmp_path_factory.mktemp("kill") / "claimed"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("LADPIPE_TEST_KILL_MARKER", str(path))  # inherited by the worker processes
        yield path


@pytest.fixture(scope="module")
def cluster(marker: Path) -> Iterator[Any]:
    """Two single-thread worker processes on loopback (the kill test leaves one: later tests need only one)."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, preload=[str(PRELOAD)]) as c:
        yield c


def _rows(out: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = json.loads((out / "table.json").read_text())["rows"]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def test_dask_table_equals_local_and_the_dataset_is_sent_once(tmp_path: Path, cluster: Any,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    ds = make_dataset(n_per_session=80)
    reducers, models = ["SubSamp4", "FullScan"], ["LR", "Ridge"]
    pickled: list[int] = []

    def counting_reduce(self: Dataset, protocol: Any) -> Any:
        pickled.append(protocol)
        return object.__reduce_ex__(self, protocol)

    monkeypatch.setattr(Dataset, "__reduce_ex__", counting_reduce, raising=False)
    sweep_dataset(ds, tmp_path / "dask", FAST, reducers, models, executor="dask",
                  scheduler=cluster.scheduler_address, progress=False)
    # sent once for 4 cells on 2 workers, not once per cell (distributed's submit pickles a task's arguments
    # twice in the client: once to size the graph, once on the wire; client.scatter once, but see share())
    assert 1 <= len(pickled) <= 2
    monkeypatch.undo()
    sweep_dataset(ds, tmp_path / "local", FAST, reducers, models, jobs=1, progress=False)
    dask_rows, local_rows = _rows(tmp_path / "dask"), _rows(tmp_path / "local")
    assert len(dask_rows) == 4 and all(r["status"] == "ok" for r in dask_rows)
    assert dask_rows == local_rows
    for cell in ("SubSamp4__LR", "FullScan__Ridge"):
        assert ((tmp_path / "dask" / "cells" / f"{cell}.pred.npz").read_bytes()
                == (tmp_path / "local" / "cells" / f"{cell}.pred.npz").read_bytes())


def test_a_dask_rerun_reuses_local_cells(tmp_path: Path, cluster: Any) -> None:
    ds = make_dataset()
    sweep_dataset(ds, tmp_path, FAST, ["SubSamp4"], ["LR"], jobs=1, progress=False)
    sweep_dataset(ds, tmp_path, FAST, ["SubSamp4"], ["LR", "Ridge"], executor="dask",
                  scheduler=cluster.scheduler_address, progress=False)
    meta = json.loads((tmp_path / "table.json").read_text())["meta"]
    assert meta["ran_this_time"] == 1 and meta["metrics"]["cells_ok"] == 2


def _kill_when_claimed(cluster: Any, marker: Path, killed: list[int], deadline: float) -> None:
    while time.monotonic() < deadline:
        if marker.exists() and marker.read_text():
            pid = int(marker.read_text())
            # by now the other cell is done and the memory manager (every 2 s) has dropped the other worker's
            # copy of the dataset: this kill loses its last copy, which the scheduler must recompute
            time.sleep(AMM_WAIT)
            for nanny in list(cluster.workers.values()):
                if nanny.pid == pid:
                    nanny.close_gracefully()  # a machine that dies for good: its nanny does not restart it
            os.kill(pid, signal.SIGKILL)  # a worker process this test's LocalCluster started
            killed.append(pid)
            return
        time.sleep(0.05)


def test_a_worker_killed_mid_sweep_loses_no_cell(tmp_path: Path, cluster: Any, marker: Path) -> None:
    ds = make_dataset(n_per_session=60)
    with distributed.Client(cluster, set_as_default=False) as client:
        pids = set(client.run(os.getpid).values())
    assert len(pids) == 2
    killed: list[int] = []
    killer = threading.Thread(target=_kill_when_claimed, args=(cluster, marker, killed, time.monotonic() + 60))
    killer.start()
    sweep_dataset(ds, tmp_path / "out", FAST, ["SlowOnce", "SubSamp4"], ["LR"], executor="dask",
                  scheduler=cluster.scheduler_address, progress=False)
    killer.join()
    assert len(killed) == 1 and killed[0] in pids  # one real worker process died mid-cell
    rows = json.loads((tmp_path / "out" / "table.json").read_text())["rows"]
    assert [(r["cell"], r["status"]) for r in rows] == [("SlowOnce__LR", "ok"), ("SubSamp4__LR", "ok")]
    assert all(r["test_rmse"] is not None for r in rows)
    with distributed.Client(cluster, set_as_default=False) as client:
        assert set(client.run(os.getpid).values()) == pids - set(killed)  # the cell ran on the survivor


def test_an_unreachable_scheduler_is_one_clear_error(tmp_path: Path, dataset: Dataset) -> None:
    with socket.socket() as s:  # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(UsageError, match=r"cannot reach the Dask scheduler at tcp://127\.0\.0\.1:\d+") as info:
        sweep_dataset(dataset, tmp_path, FAST, ["SubSamp4"], ["LR"], executor="dask",
                      scheduler=f"tcp://127.0.0.1:{port}", progress=False, connect_timeout=1.0)
    assert time.monotonic() - t0 < 15
    assert "\n" not in str(info.value) and "dask scheduler" in str(info.value)


def test_cluster_settings_come_from_the_cli_then_params(tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    params.write_text("cluster:\n  executor: dask\n  scheduler: tcp://127.0.0.1:8786\n")
    assert cluster_settings(load_params(params).cluster, None, None) == ("dask", "tcp://127.0.0.1:8786")
    assert cluster_settings(load_params(params).cluster, "local", None) == ("local", "tcp://127.0.0.1:8786")
    assert cluster_settings(load_params(tmp_path / "absent.yaml").cluster, None, None) == ("local", None)
    params.write_text("cluster:\n  executor: dask\n")
    with pytest.raises(UsageError, match="--scheduler"):
        cluster_settings(load_params(params).cluster, None, None)
    params.write_text("cluster:\n  workers: 3\n")
    with pytest.raises(UsageError, match="'cluster' must be a mapping"):
        cluster_settings(load_params(params).cluster, None, None)


def test_the_cli_reports_an_unreachable_scheduler_in_one_line(tmp_path: Path, dataset: Dataset,
                                                              monkeypatch: pytest.MonkeyPatch,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    import ladpipe.dataset
    from ladpipe.cli import main

    monkeypatch.setattr(ladpipe.dataset, "load_dataset", lambda folder: dataset)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(SystemExit) as info:
        main(["sweep", "--dataset", str(tmp_path / "dataset"), "--out", str(tmp_path / "out"), "--params",
              str(tmp_path / "none.yaml"), "--reducers", "SubSamp4", "--models", "LR", "--executor", "dask",
              "--scheduler", f"tcp://127.0.0.1:{port}"])
    assert info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: cannot reach the Dask scheduler at tcp://127.0.0.1:{port}") and "\n" not in err


def test_workers_running_other_code_are_refused(cluster: Any) -> None:
    from ladpipe.learn.distributed import check_workers

    with distributed.Client(cluster, set_as_default=False) as client:
        assert check_workers(client, lambda: "same everywhere") >= 1
        with pytest.raises(UsageError, match="run other ladpipe code"):
            check_workers(client, lambda: str(os.getpid()))  # differs in every process
