"""The sweep: every reducer x model cell, cached by content, run in parallel, collected into one table.

Layout of ``out/``: ``cells/<reducer>__<model>.json`` (one per cell, written as soon as the cell ends, so an
interrupted sweep resumes where it stopped), ``table.csv`` and ``table.json`` (every requested cell),
``metrics.json`` (DVC metrics: the selected cell, chosen on the training courses only, the baseline, the
test course's hindsight best, their RMSEs against the dataset's measured floor; :mod:`ladpipe.learn.tables`
writes these three) and ``.cache/`` (fitted
autoencoders, keyed by their training rows). A cell is reused when its key (dataset hash, cell, sweep params,
code version) matches; failed cells are retried, and fail the sweep unless it is asked to tolerate them.

Executors: ``local`` (in-process for one job, else joblib's loky processes, each writing its own cell files) and
``dask`` (:mod:`ladpipe.learn.distributed`: the dataset sent to the cluster once, cells as tasks, every record
returned and written here, so workers need only ladpipe installed, not this folder). Both give the same table.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from ladpipe.dataset.model import Dataset
from ladpipe.errors import DataError, UsageError
from ladpipe.io import claim, owned_dir, read_json, write_json
from ladpipe.learn.cache import code_version, dataset_digest, digest
from ladpipe.learn.cell import cell_name, cell_record, warm_reducer
from ladpipe.learn.config import SweepParams, sweep_params
from ladpipe.learn.models import GRID_MODELS, MODELS
from ladpipe.learn.reducers import NoScan, ScanPCA
from ladpipe.learn.registry import EXPENSIVE, REDUCERS, make_reducer
from ladpipe.learn.tables import check_failed, select_names, write_tables
from ladpipe.learn.threads import single_thread
from ladpipe.params import EXECUTORS, ClusterParams, load_params

__all__ = ["cell_key", "cluster_settings", "expected_seconds", "run_sweep", "sweep_dataset"]


def cell_key(data_hash: str, reducer: str, model: str, params: SweepParams) -> str:
    """The content key of one cell's result (of the per-model final-fit settings, only this model's)."""
    return digest([data_hash, reducer, model, params.budget_key(), params.final_fit(model), code_version()])


def cluster_settings(cluster: ClusterParams, executor: str | None, scheduler: str | None) -> tuple[str, str | None]:
    """The executor and scheduler: the CLI's if given, else params.yaml's ``cluster:`` section (``cluster``)."""
    executor = executor or cluster.executor
    scheduler = scheduler or cluster.scheduler
    if executor not in EXECUTORS:
        raise UsageError(f"unknown executor {executor!r}", fix=f"use one of {', '.join(EXECUTORS)}")
    if executor == "dask" and not scheduler:
        raise UsageError("--executor dask needs --scheduler ADDRESS", fix="e.g. --scheduler tcp://host:8786")
    return executor, scheduler


def run_sweep(dataset_dir: str | Path, out: str | Path, *, params_path: str | Path = "params.yaml",
              reducers: str | None = None, models: str | None = None, executor: str | None = None,
              scheduler: str | None = None, jobs: int = 2, allow_failed: bool = False) -> Path:
    """Load the dataset, run the requested cells and write the table; returns ``out/table.csv``.

    A failed cell raises :class:`CellsFailedError` unless ``allow_failed`` or ``sweep.allow_failed``.
    ``reducers`` / ``models``: comma-separated names (default: the params' lists); ``executor``: ``local``
    or ``dask`` (with ``scheduler``); ``jobs``: cells run side by side by the local executor::

        from ladpipe.learn import run_sweep
        table = run_sweep("data/dataset", "reports/sweep", params_path="params.yaml", models="Ridge")
        print(table.read_text())
    """
    dataset_dir, out, params_path = Path(dataset_dir), Path(out), Path(params_path)
    claim(out, inputs=[dataset_dir, params_path])  # refused before any work (marked when the cells start)
    settings = load_params(params_path)
    params = sweep_params(settings)
    executor, scheduler = cluster_settings(settings.cluster, executor, scheduler)
    reducer_names = select_names(reducers if reducers is not None else params.reducers, REDUCERS, "reducer")
    # null = the 2019 grid's 11 models (GRID_MODELS); other registered models (GP-SE-ARD) only when named
    model_names = select_names(models if models is not None else params.models, MODELS, "model", GRID_MODELS)
    from ladpipe.dataset import load_dataset

    dataset = load_dataset(dataset_dir)
    return sweep_dataset(dataset, out, params, reducer_names, model_names, executor=executor,
                         scheduler=scheduler, jobs=jobs, allow_failed=allow_failed or params.allow_failed,
                         inputs=[dataset_dir, params_path])


def _run_cell(dataset: Dataset, reducer: str, model: str, *, params: SweepParams, key: str, cells_dir: Path,
              cache_dir: Path) -> dict[str, Any]:
    """Evaluate one cell in a local worker and write its JSON (and test predictions) under ``cells_dir``."""
    doc = cell_record(dataset, reducer, model, params=params, key=key, cache_dir=cache_dir,
                      pred_path=cells_dir / f"{cell_name(reducer, model)}.pred.npz")
    write_json(cells_dir / f"{doc['cell']}.json", doc)
    return doc


def _read_cell(path: Path) -> dict[str, Any] | None:
    """A cell's record, or None where there is none that reads (the cell runs again)."""
    try:
        doc = read_json(path, fix="rerun `ladpipe sweep`", missing_ok=True)
    except DataError:
        return None
    return doc if isinstance(doc, dict) else None


def _parallel(tasks: list[Any], jobs: int) -> Iterator[Any]:
    """Run joblib ``delayed`` tasks: in-process for one job, else loky processes that exit with this one."""
    if not tasks:
        return iter(())
    if jobs <= 1:
        return (fn(*args, **kwargs) for fn, args, kwargs in tasks)
    from joblib import Parallel, delayed

    parent = os.getpid()
    guarded = [delayed(_in_worker)(parent, fn, args, kwargs) for fn, args, kwargs in tasks]
    results: Iterator[Any] = Parallel(n_jobs=jobs, return_as="generator_unordered")(guarded)
    return results


_WATCHED: list[int] = []


WATCH_S = 0.5
"""How often a worker checks that the sweep that started it is alive."""


def _in_worker(parent: int, fn: Any, args: Any, kwargs: Any) -> Any:
    """Run one task in a loky worker, first making sure the worker dies with ``parent``.

    loky keeps its workers after the tasks (for reuse) and nothing stops them when the sweep is killed
    (SIGKILL, the OOM killer, a CI timeout): they would go on fitting and writing cell records. A daemon
    thread in each worker exits the process once ``parent`` is gone: a child of it is reparented when it
    dies (``getppid`` changes); a worker started some other way polls for the process itself.
    """
    if not _WATCHED:
        _WATCHED.append(parent)
        direct = os.getppid() == parent
        if not direct and not _exists(parent):
            os._exit(1)  # the sweep died before this worker's first task
        threading.Thread(target=_watch, args=(parent, direct), name="ladpipe-parent-watch", daemon=True).start()
    return fn(*args, **kwargs)


def _watch(parent: int, direct: bool) -> None:
    while os.getppid() == parent if direct else _exists(parent):
        time.sleep(WATCH_S)
    os._exit(1)


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_dataset(dataset: Dataset, out: Path, params: SweepParams, reducers: Sequence[str], models: Sequence[str],
                  *, executor: str = "local", scheduler: str | None = None, jobs: int = 2,
                  progress: bool = True, connect_timeout: float = 5.0, allow_failed: bool | None = None,
                  inputs: Sequence[str | Path] = ()) -> Path:
    """Run (or reuse) every ``reducers x models`` cell on ``dataset`` and write the results under ``out``.

    ``out`` is written in place (cells resume), so it must be ladpipe's: absent, empty or marked, and apart
    from the command's ``inputs`` (:func:`ladpipe.io.owned_dir`).

    The tables are written in any case; then, if a cell failed, :class:`CellsFailedError` is raised unless
    ``allow_failed`` (None: ``params.allow_failed``).

    ``executor="dask"`` sends the cells to the scheduler at ``scheduler`` (see :mod:`ladpipe.learn.distributed`);
    the dataset is scattered once and every record is written here, so workers need no shared storage.
    """
    from joblib import delayed
    from tqdm import tqdm

    if not dataset.train_mask.any():
        raise UsageError("the dataset has no training rows", fix="check the protocol's split")
    cells_dir, cache_dir = owned_dir(out, inputs=inputs) / "cells", out / ".cache"
    cells_dir.mkdir(parents=True, exist_ok=True)
    data_hash = dataset_digest(dataset)
    todo: list[tuple[str, str, str]] = []
    cost: dict[tuple[str, str], float] = {}
    for r in reducers:
        for m in models:
            key = cell_key(data_hash, r, m, params)
            old = _read_cell(cells_dir / f"{cell_name(r, m)}.json")
            if old is None or old.get("key") != key or old.get("status") != "ok":
                todo.append((r, m, key))
                cost[r, m] = expected_seconds(r, m, dataset.n_scan, old)
    todo.sort(key=lambda c: -cost[c[0], c[1]])  # longest first: two workers finish together (stable for ties)
    warm = sorted({r for r, _, _ in todo if r in EXPENSIVE})
    run_started = time.perf_counter()
    bar = tqdm(total=len(todo) + len(warm), desc="sweep", unit="cell", disable=not progress or None,
               file=sys.stderr)
    if executor == "dask":
        if not scheduler:
            raise UsageError("--executor dask needs --scheduler ADDRESS", fix="e.g. --scheduler tcp://host:8786")
        from ladpipe.learn.distributed import sweep_cells

        for item in sweep_cells(dataset, todo, warm, params=params, cells_dir=cells_dir, cache_dir=cache_dir,
                                scheduler=scheduler, connect_timeout=connect_timeout):
            if isinstance(item, dict):
                bar.set_postfix_str(f"{item['cell']} {item['status']}")
            bar.update(1)
    else:
        # One queue, in dispatch order: the autoencoders' fits first, then the other cells longest first, then the
        # autoencoder cells (their fits are cached by then), so no worker idles at a barrier after the warm-up.
        # A cell that found its autoencoder missing would fit and cache the same one: the order is a speed-up only.
        # (-7 % sweep wall on 6 reducers x 3 models, 3 same-run pairs: benchmarks/results/sweep_queue.md)
        tasks = [delayed(warm_reducer)(dataset, r, params, cache_dir) for r in warm]
        tasks += [delayed(_run_cell)(dataset, r, m, params=params, key=key, cells_dir=cells_dir, cache_dir=cache_dir)
                  for r, m, key in sorted(todo, key=lambda c: c[0] in warm)]  # stable: longest first within each
        for doc in _parallel(tasks, jobs):
            if isinstance(doc, dict):
                bar.set_postfix_str(f"{doc['cell']} {doc['status']}")
            bar.update(1)
    bar.close()
    docs = [d for r in reducers for m in models if (d := _read_cell(cells_dir / f"{cell_name(r, m)}.json"))]
    caps = _cap_costs(dataset, docs, params, cells_dir=cells_dir, cache_dir=cache_dir, jobs=jobs)
    table = write_tables(out, docs, dataset, params, ran=len(todo), seconds=time.perf_counter() - run_started,
                         cap_costs=caps)
    if not (params.allow_failed if allow_failed is None else allow_failed):
        check_failed(out, docs)
    return table


def _cap_cost_task(dataset: Dataset, doc: dict[str, Any], params: SweepParams, *, path: Path, key: str,
                   cache_dir: Path) -> dict[str, Any]:
    """One capped cell's :func:`ladpipe.learn.caps.cap_cost` (one thread), written to ``path`` with its key."""
    from ladpipe.learn.caps import cap_cost

    with single_thread():
        result = {"key": key, **cap_cost(dataset, doc, params, cache_dir)}
    write_json(path, result)
    return result


def _cap_costs(dataset: Dataset, docs: list[dict[str, Any]], params: SweepParams, *, cells_dir: Path,
               cache_dir: Path, jobs: int) -> dict[str, dict[str, Any]]:
    """What each capped model's row cap cost (:mod:`ladpipe.learn.caps`), per model; reused while the cell's key
    and ``cap_check_rows`` are unchanged (``cells/<cell>.capcost.json``)."""
    from joblib import delayed

    from ladpipe.learn.caps import capped_cells

    found: dict[str, dict[str, Any]] = {}
    tasks = []
    for model, doc in capped_cells(docs, int(dataset.train_mask.sum()), params).items():
        path = cells_dir / f"{doc['cell']}.capcost.json"
        key = digest([doc.get("key"), params.cap_check_rows])
        old = _read_cell(path)
        if old is not None and old.get("key") == key:
            found[model] = old
        else:
            tasks.append(delayed(_cap_cost_task)(dataset, doc, params, path=path, key=key, cache_dir=cache_dir))
    for result in _parallel(tasks, jobs):
        found[result["cell"].split("__", 1)[1]] = result
    return {m: {k: v for k, v in found[m].items() if k != "key"} for m in sorted(found)}


#: Rough single-core seconds of one cell per model with no scan columns (quiet machine, 4,331 training rows) and
#: their growth per 100 scan columns kept: only an ordering for the scheduler, never a result.
_MODEL_COST: dict[str, tuple[float, float]] = {
    "GP-Matern32-ARD": (60.0, 1.0), "GP-SE-ARD": (60.0, 1.0), "GP-SE": (25.0, 0.3), "GP-Matern32": (25.0, 0.3),
    "RandomForest": (20.0, 1.0), "SVR-Gauss": (15.0, 1.0), "SVR-Poly": (15.0, 1.0), "GradBoost": (12.0, 0.5),
}


def _width(reducer: str, n_scan: int) -> int:
    """Scan columns a reducer keeps, from its unfitted parameters (PCA's count is data-dependent: guessed at 30).

    A name not registered here (a reducer only the Dask workers register) counts as the full scan.
    """
    if reducer not in REDUCERS:
        return n_scan
    red = make_reducer(reducer, n_scan, 0)
    if isinstance(red, NoScan):
        return 0
    if isinstance(red, ScanPCA):
        return 30
    size = getattr(red, "n_bins", None) or getattr(red, "n_components", None)
    return min(int(size), n_scan) if size else n_scan


def expected_seconds(reducer: str, model: str, n_scan: int, previous: dict[str, Any] | None = None) -> float:
    """A cell's expected run time, for longest-first scheduling: its last run's time when one is on record
    (whatever its key), else :data:`_MODEL_COST` scaled by the reduced width."""
    seconds = ((previous or {}).get("seconds") or {}).get("total")
    if isinstance(seconds, int | float) and seconds > 0:
        return float(seconds)
    base, growth = _MODEL_COST.get(model, (8.0, 0.2))
    return base * (1.0 + growth * _width(reducer, n_scan) / 100.0)
