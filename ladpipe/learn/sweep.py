"""The sweep: every reducer x model cell, cached by content, run in parallel, collected into one table.

Layout of ``out/``: ``cells/<reducer>__<model>.json`` (one per cell, written as soon as the cell ends, so an
interrupted sweep resumes where it stopped), ``table.csv`` and ``table.json`` (every requested cell),
``metrics.json`` (DVC metrics: the selected cell, chosen on the training courses only, the baseline, the
test course's hindsight best, their RMSEs against the dataset's measured floor) and ``.cache/`` (fitted
autoencoders, keyed by their training rows). A cell is reused when its key (dataset hash, cell, sweep params,
code version) matches; failed cells are retried, and fail the sweep unless it is asked to tolerate them.

Executors: ``local`` (in-process for one job, else joblib's loky processes, each writing its own cell files) and
``dask`` (:mod:`ladpipe.learn.distributed`: the dataset sent to the cluster once, cells as tasks, every record
returned and written here, so workers need only ladpipe installed, not this folder). Both give the same table.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.dataset.model import Dataset
from ladpipe.errors import LadpipeError, UsageError
from ladpipe.io import atomic_path, claim, owned_dir, write_json
from ladpipe.learn.cache import code_version, dataset_digest, digest
from ladpipe.learn.cell import _training_folds, cell_name, evaluate_cell, fit_reducer
from ladpipe.learn.config import SweepParams, load_sweep_params
from ladpipe.learn.errors import CellsFailedError
from ladpipe.learn.evaluate import relative_improvement
from ladpipe.learn.folds import leave_one_group_out
from ladpipe.learn.models import GRID_MODELS, MODELS
from ladpipe.learn.reducers import NoScan, ScanPCA
from ladpipe.learn.registry import EXPENSIVE, REDUCERS, make_reducer
from ladpipe.learn.threads import single_thread
from ladpipe.learn.tuning import time_cap_bound
from ladpipe.yamlfile import read_yaml

__all__ = ["EXECUTORS", "budget_given", "cell_key", "check_failed", "cluster_settings", "expected_seconds",
           "measured_floor", "row_caps", "run_sweep", "select_names", "selection_rule", "sweep_dataset", "write_tables"]

EXECUTORS = ("local", "dask")
_CELL_ERRORS = (LadpipeError, ValueError, ArithmeticError, RuntimeError, MemoryError, np.linalg.LinAlgError)


def select_names(spec: str | Sequence[str] | None, known: Iterable[str], kind: str,
                 default: Sequence[str] | None = None) -> list[str]:
    """Names from a comma-separated string or list (None = ``default``, else all), in registry order, unknown ones
    refused."""
    known = list(known)
    if spec is None:
        return list(default) if default is not None else known
    wanted = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else list(spec)
    wanted = [w for w in wanted if w]
    bad = [w for w in wanted if w not in known]
    if bad or not wanted:
        raise UsageError(f"unknown {kind} name(s): {', '.join(bad) or '(none given)'}",
                         fix=f"choose from {', '.join(known)}")
    return [k for k in known if k in wanted]


def cell_key(data_hash: str, reducer: str, model: str, params: SweepParams) -> str:
    """The content key of one cell's result (of the per-model final-fit settings, only this model's)."""
    return digest([data_hash, reducer, model, params.budget_key(), params.final_fit(model), code_version()])


def cluster_settings(params_path: Path | None, executor: str | None, scheduler: str | None
                     ) -> tuple[str, str | None]:
    """The executor and scheduler: the CLI's if given, else ``params.yaml``'s ``cluster:`` section, else local."""
    section: Any = {}
    if params_path is not None and params_path.exists():
        doc = read_yaml(params_path, UsageError, fix="fix the YAML") or {}
        section = (doc.get("cluster") or {}) if isinstance(doc, dict) else {}
    if not isinstance(section, dict) or set(section) - {"executor", "scheduler"}:
        raise UsageError("'cluster' must be a mapping with executor and scheduler", path=params_path,
                         fix="e.g. cluster: {executor: dask, scheduler: tcp://host:8786}")
    executor = executor or section.get("executor") or "local"
    scheduler = scheduler or section.get("scheduler")
    if executor not in EXECUTORS:
        raise UsageError(f"unknown executor {executor!r}", fix=f"use one of {', '.join(EXECUTORS)}")
    if executor == "dask" and not scheduler:
        raise UsageError("--executor dask needs --scheduler ADDRESS", fix="e.g. --scheduler tcp://host:8786")
    return str(executor), None if scheduler is None else str(scheduler)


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
    params = load_sweep_params(params_path)
    executor, scheduler = cluster_settings(params_path, executor, scheduler)
    reducer_names = select_names(reducers if reducers is not None else params.reducers, REDUCERS, "reducer")
    # null = the 2019 grid's 11 models (GRID_MODELS); other registered models (GP-SE-ARD) only when named
    model_names = select_names(models if models is not None else params.models, MODELS, "model", GRID_MODELS)
    from ladpipe.dataset import load_dataset

    dataset = load_dataset(dataset_dir)
    return sweep_dataset(dataset, out, params, reducer_names, model_names, executor=executor,
                         scheduler=scheduler, jobs=jobs, allow_failed=allow_failed or params.allow_failed,
                         inputs=[dataset_dir, params_path])


def _warm_reducer(dataset: Dataset, reducer: str, params: SweepParams, cache_dir: Path) -> str:
    """Fit (and cache) every fit of an expensive reducer the cells will ask for."""
    train = dataset.subset(dataset.train_mask)
    row_sets = [tr for tr, _ in _training_folds(train, params)] + [np.arange(train.X.shape[0])]
    if params.loco:
        row_sets += [tr for _, tr, _ in leave_one_group_out(train.course)]
    with single_thread():
        for rows in row_sets:
            fit_reducer(reducer, train.X[rows], n_scan=train.n_scan, seed=params.seed, cache_dir=cache_dir)
    return reducer


def _cell_doc(dataset: Dataset, reducer: str, model: str, *, params: SweepParams, key: str, cache_dir: Path,
              pred_path: Path) -> dict[str, Any]:
    """Evaluate one cell (one thread); failures become an error record."""
    t0 = time.perf_counter()
    doc: dict[str, Any] = {"cell": cell_name(reducer, model), "reducer": reducer, "model": model, "key": key}
    try:
        with single_thread():
            doc.update(evaluate_cell(dataset, reducer, model, params, cache_dir, pred_path=pred_path))
        doc["status"] = "ok"
    except _CELL_ERRORS as err:
        line = err.line() if isinstance(err, LadpipeError) else f"{type(err).__name__}: {err}"
        doc.update({"status": "error", "error": line, "seconds": {"total": time.perf_counter() - t0}})
    return doc


def _run_cell(dataset: Dataset, reducer: str, model: str, *, params: SweepParams, key: str, cells_dir: Path,
              cache_dir: Path) -> dict[str, Any]:
    """Evaluate one cell in a local worker and write its JSON (and test predictions) under ``cells_dir``."""
    doc = _cell_doc(dataset, reducer, model, params=params, key=key, cache_dir=cache_dir,
                    pred_path=cells_dir / f"{cell_name(reducer, model)}.pred.npz")
    write_json(cells_dir / f"{doc['cell']}.json", doc)
    return doc


def _worker_cache(cache_dir: Path) -> Path:
    """``cache_dir`` where this worker can write it (shared storage), else a content-keyed cache in its tmp."""
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        if os.access(cache_dir, os.W_OK):
            return cache_dir
    except OSError:
        pass
    return Path(tempfile.gettempdir()) / "ladpipe-cache"


def _remote_cell(dataset: Dataset, cell: tuple[str, str, str], params: SweepParams, cache_dir: Path
                 ) -> tuple[dict[str, Any], bytes | None]:
    """A Dask task: the ``(reducer, model, key)`` cell's record and its test-prediction ``.npz`` bytes."""
    reducer, model, key = cell
    with tempfile.TemporaryDirectory(prefix="ladpipe-cell-") as tmp:
        pred_path = Path(tmp) / "pred.npz"
        doc = _cell_doc(dataset, reducer, model, params=params, key=key, cache_dir=_worker_cache(cache_dir),
                        pred_path=pred_path)
        return doc, (pred_path.read_bytes() if pred_path.exists() else None)


def _code_version() -> str:
    return code_version()


def _remote_warm(dataset: Dataset, reducer: str, params: SweepParams, cache_dir: Path) -> str:
    """A Dask task: :func:`_warm_reducer` into the worker's cache."""
    return _warm_reducer(dataset, reducer, params, _worker_cache(cache_dir))


def _save_remote(cells_dir: Path, doc: dict[str, Any], pred: bytes | None) -> None:
    """Write a remote cell's predictions, then its record (the record's presence means the cell is done)."""
    if pred is not None:
        with atomic_path(cells_dir / f"{doc['cell']}.pred.npz") as tmp:
            tmp.write_bytes(pred)
    write_json(cells_dir / f"{doc['cell']}.json", doc)


def _killed_doc(reducer: str, model: str, key: str, err: BaseException) -> dict[str, Any]:
    return {"cell": cell_name(reducer, model), "reducer": reducer, "model": model, "key": key, "status": "error",
            "error": f"the cell killed its Dask workers: {str(err).splitlines()[0] if str(err) else err!r}"}


def _run_on_dask(dataset: Dataset, todo: list[tuple[str, str, str]], warm: list[str], *, params: SweepParams,
                 cells_dir: Path, cache_dir: Path, scheduler: str, connect_timeout: float
                 ) -> Iterator[dict[str, Any] | str]:
    """Warm the expensive reducers, then run the cells on the cluster; yields each warmed name / cell record."""
    from ladpipe.learn.distributed import check_workers, connect, run_tasks, share

    client = connect(scheduler, timeout=connect_timeout)
    try:
        check_workers(client, _code_version, timeout=connect_timeout)
        cache = cache_dir.resolve()
        handle = share(client, dataset)
        warm_tasks = [(f"warm-{r}-{uuid.uuid4().hex[:8]}", _remote_warm, (r, params, cache)) for r in warm]
        for _, name in run_tasks(client, handle, warm_tasks):
            yield str(name)
        cells = {f"cell-{cell_name(r, m)}-{uuid.uuid4().hex[:8]}": (r, m, key) for r, m, key in todo}
        tasks = [(k, _remote_cell, ((r, m, key), params, cache)) for k, (r, m, key) in cells.items()]
        for task_key, result in run_tasks(client, handle, tasks):
            if isinstance(result, BaseException):
                doc, pred = _killed_doc(*cells[task_key], result), None
            else:
                doc, pred = result
            _save_remote(cells_dir, doc, pred)
            yield doc
    finally:
        client.close()  # type: ignore[no-untyped-call]


def _read_cell(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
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
        for item in _run_on_dask(dataset, todo, warm, params=params, cells_dir=cells_dir, cache_dir=cache_dir,
                                 scheduler=scheduler, connect_timeout=connect_timeout):
            if isinstance(item, dict):
                bar.set_postfix_str(f"{item['cell']} {item['status']}")
            bar.update(1)
    else:
        # One queue, in dispatch order: the autoencoders' fits first, then the other cells longest first, then the
        # autoencoder cells (their fits are cached by then), so no worker idles at a barrier after the warm-up.
        # A cell that found its autoencoder missing would fit and cache the same one: the order is a speed-up only.
        # (-7 % sweep wall on 6 reducers x 3 models, 3 same-run pairs: benchmarks/results/sweep_queue.md)
        tasks = [delayed(_warm_reducer)(dataset, r, params, cache_dir) for r in warm]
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


def _test_rmse(doc: dict[str, Any]) -> float:
    value = (doc.get("metrics") or {}).get("test_rmse")
    return float(value) if isinstance(value, int | float) else float("nan")


def _cv_rmse(doc: dict[str, Any]) -> float:
    value = (doc.get("metrics") or {}).get("cv_rmse")
    return float(value) if isinstance(value, int | float) else float("nan")


def _ratio(value: Any, floor: float | None) -> float | None:
    """``value / floor``, or None where either is missing."""
    if not isinstance(value, int | float) or not floor or not np.isfinite(value):
        return None
    return float(value) / floor


def _mapping(value: Any) -> dict[str, Any]:
    return value if isinstance(value, dict) else {}


def measured_floor(info: dict[str, Any]) -> dict[str, Any]:
    """The RMSE a perfect model would reach, per split, from the dataset's ``info.json``, and which it is.

    ``floor.truth_rmse`` (the simulator's true function on the dataset's own rows) where the dataset measured it,
    else ``floor.noise_std``, else the older ``noise_floor`` (the sessions' noise setting); a dataset with none
    (real recordings) gives nulls. Returns ``{"test", "train", "kind", "source", "noise_std"}`` (the last: the
    test noise std whichever kind is used, for the report's context).
    """
    floor = _mapping(info.get("floor"))
    old = _mapping(info.get("noise_floor"))
    found = {kind: (_number(_mapping(floor.get(kind)).get("test")), _number(_mapping(floor.get(kind)).get("train")))
             for kind in ("truth_rmse", "noise_std")}
    if found["noise_std"][0] is None:
        found["noise_std"] = (_number(old.get("rmse_test")), _number(old.get("rmse_train")))
    for kind in ("truth_rmse", "noise_std"):
        test, train = found[kind]
        if test is not None:
            source = floor.get("source") if floor else old.get("source")
            return {"test": test, "train": train, "kind": kind, "source": source, "noise_std": found["noise_std"][0]}
    return {"test": None, "train": None, "kind": None, "source": None, "noise_std": None}


def _number(value: Any) -> float | None:
    """A positive finite number, else None."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value) and value > 0
    return float(value) if ok else None


def selection_rule(params: SweepParams) -> str:
    """How the shipped cell is chosen, in words: the lowest CV RMSE (the tuning objective), on the training
    courses only, never the test course; ties go to the earlier cell in registry order."""
    return f"lowest cv_rmse ({params.folds} {params.n_folds}-fold CV on the training courses only)"


def _row(doc: dict[str, Any], base: float, fullscan: dict[str, float], tracks: list[str],
         floor: dict[str, Any]) -> dict[str, Any]:
    metrics = doc.get("metrics") or {}
    tuning = doc.get("tuning") or {}
    ci = metrics.get("test_rmse_ci") or [None, None]
    value = _test_rmse(doc)
    row: dict[str, Any] = {
        "cell": doc["cell"], "reducer": doc["reducer"], "model": doc["model"], "status": doc.get("status"),
        "test_rmse": value if np.isfinite(value) else None, "test_rmse_ci_low": ci[0], "test_rmse_ci_high": ci[1],
        "test_over_floor": _ratio(value, floor["test"]),
        "test_rmse_help": metrics.get("test_rmse_help"),
        **{f"test_rmse_{t}": (metrics.get("test_rmse_by_track") or {}).get(t) for t in tracks},
        "cv_rmse": metrics.get("cv_rmse"), "loco_rmse": (metrics.get("loco_rmse") or {}).get("mean"),
        "rel_baseline": relative_improvement(value, base),
        "rel_fullscan": relative_improvement(value, fullscan.get(doc["model"], float("nan"))),
        "trials_run": tuning.get("trials_run"), "trials_given": tuning.get("trials_given"),
        "tune_seconds_used": tuning.get("seconds_used"), "tune_seconds_given": tuning.get("seconds_given"),
        "time_capped": time_cap_bound(tuning) if tuning else None,
        "seconds_total": (doc.get("seconds") or {}).get("total"),
        "hyper": json.dumps(doc.get("hyper") or {}, sort_keys=True), "error": doc.get("error", ""),
    }
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}


def _summary(doc: dict[str, Any] | None, floor: dict[str, Any], **label: Any) -> dict[str, Any] | None:
    if doc is None:
        return None
    m = doc.get("metrics") or {}
    out = {"cell": doc["cell"], "reducer": doc["reducer"], "model": doc["model"], **label,
           "cv_rmse": m.get("cv_rmse"), "loco_rmse": (m.get("loco_rmse") or {}).get("mean"),
           "test_rmse": m.get("test_rmse"), "test_rmse_ci": m.get("test_rmse_ci"),
           "test_rmse_by_session": m.get("test_rmse_by_session"),
           "test_over_floor": _ratio(m.get("test_rmse"), floor["test"])}
    if m.get("test_rmse_training_delay") is not None:  # test sessions paired along their own delay paths
        out["test_rmse_training_delay"] = m["test_rmse_training_delay"]
    return out


def row_caps(params: SweepParams) -> dict[str, dict[str, int | None]]:
    """Each model's row caps: final fit (:meth:`SweepParams.fit_cap`), tuning folds and leave-one-course-out
    fits (``tune_max_train``); None = every training row."""
    return {name: {"fit": params.fit_cap(name), "tune": params.tune_max_train, "loco": params.loco_cap(name)}
            for name in MODELS}


def budget_given(params: SweepParams) -> dict[str, str]:
    """What each model was given per cell, in words (the report prints it): tuning method, trials or likelihood
    evaluations, folds, the work bound of each tuning fit, and the rows of the final fit."""
    from ladpipe.learn.models import FOREST_TREES, SVR_MAX_ITER, TUNE_FOREST_TREES, TUNE_SVR_MAX_ITER

    folds = f"{params.n_folds} {params.folds} folds of the training courses, each tuning fit on <= " \
            f"{params.tune_max_train:,} rows"
    trials = f"{params.trials} TPE trials ({params.startup_trials} random, median pruning after them) over {folds}"
    out: dict[str, str] = {}
    for name, spec in MODELS.items():
        cap = params.fit_cap(name)
        rows = "all rows" if cap is None else f"<= {cap:,} rows"
        if spec.tuning == "marginal-likelihood":
            evals = params.gp_evals_ard if "ARD" in name else params.gp_evals
            text = (f"marginal likelihood, each fit capped at {evals:g} full-size evaluations; one fit per fold of "
                    f"{folds} for the CV RMSE; final fit on {rows}")
            if cap is not None and params.gp_condition_all:
                points = "those rows" if params.gp_inducing is None or params.gp_inducing >= cap else (
                    f"{params.gp_inducing:,} of those rows")
                text += f", then conditioned on every row through {points} as inducing points"
        elif not spec.space:
            text = f"nothing to tune; CV over {folds}; final fit on {rows}"
        else:
            text = f"{trials}; final fit on {rows}"
        if spec.kernel_svr:
            text += (f"; libsvm <= {TUNE_SVR_MAX_ITER:,} iterations per tuning fit, <= {SVR_MAX_ITER:,} in the "
                     "final fit")
        if name == "RandomForest":
            text += f"; {TUNE_FOREST_TREES} trees per tuning fit, {FOREST_TREES} in the final fit"
        out[name] = text
    return out


def write_tables(out: Path, docs: list[dict[str, Any]], dataset: Dataset, params: SweepParams, *, ran: int,
                 seconds: float, cap_costs: dict[str, dict[str, Any]] | None = None) -> Path:
    """Write ``table.csv``, ``table.json`` and ``metrics.json`` from the cell records; returns the CSV path.

    ``selected`` is the cell ``ladpipe train`` ships, chosen by :func:`selection_rule` on the training courses;
    ``hindsight_best`` is the cell with the lowest test RMSE, for reference only: choosing it would let the test
    course pick the model and bias every figure reported on it.
    """
    ok = [d for d in docs if d.get("status") == "ok"]
    scored = [d for d in ok if np.isfinite(_test_rmse(d))]
    by_cell = {d["cell"]: d for d in ok}
    floor = measured_floor(dataset.info)
    baseline = by_cell.get(cell_name(params.baseline_reducer, params.baseline_model))
    base = _test_rmse(baseline) if baseline else float("nan")
    fullscan = {d["model"]: _test_rmse(d) for d in scored if d["reducer"] == "FullScan"}
    tracks = sorted({t for d in scored for t in ((d.get("metrics") or {}).get("test_rmse_by_track") or {})})
    rows = [_row(d, base, fullscan, tracks, floor) for d in docs]
    selected = min((d for d in ok if np.isfinite(_cv_rmse(d))), key=_cv_rmse, default=None)
    hindsight = min(scored, key=_test_rmse, default=None)
    failed = [d["cell"] for d in docs if d.get("status") != "ok"]
    metrics = {
        "selected": _summary(selected, floor), "chosen_by": selection_rule(params) if selected else None,
        "baseline": _summary(baseline, floor),
        "selected_vs_baseline": relative_improvement(_test_rmse(selected), base) if selected else None,
        "hindsight_best": _summary(hindsight, floor, hindsight=True),
        "floor_rmse": floor["test"], "floor_kind": floor["kind"], "floor_rmse_train": floor["train"],
        "cells": len(docs), "cells_ok": len(ok), "cells_failed": len(failed), "failed_cells": failed,
        # a cell whose time cap bound may give another result on another run (see ladpipe.learn.tuning)
        "cells_time_capped": sum(1 for d in ok if time_cap_bound(d.get("tuning") or {})),
        # per capped model, its best cell's test RMSE at the cap and on more rows (ladpipe.learn.caps)
        "cap_cost": cap_costs or {},
    }
    meta = {"params": params.budget_key(), "dataset_hash": dataset_digest(dataset), "code_version": code_version(),
            "models": {name: {"tuning": spec.tuning, "max_train": params.fit_cap(name), "note": spec.note}
                       for name, spec in MODELS.items()},
            "row_caps": row_caps(params), "given": budget_given(params), "n_train": int(dataset.train_mask.sum()),
            "gp_final_fit": {"condition_all": params.gp_condition_all, "inducing": params.gp_inducing},
            "floor": floor,
            "ran_this_time": ran, "seconds_this_time": seconds, "metrics": metrics}
    write_json(out / "table.json", _clean({"meta": meta, "rows": rows}))
    write_json(out / "metrics.json", _clean(metrics))
    csv_path = out / "table.csv"
    with atomic_path(csv_path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["cell"], lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return csv_path


def check_failed(out: Path, docs: list[dict[str, Any]]) -> None:
    """Raise :class:`CellsFailedError` naming every failed cell (and the first error) if any failed."""
    failed = [d for d in docs if d.get("status") != "ok"]
    if not failed:
        return
    first = str(failed[0].get("error") or "no error recorded").splitlines()[0][:160]
    names = ", ".join(d["cell"] for d in failed)
    raise CellsFailedError(f"{len(failed)} of {len(docs)} cells failed: {names} (first: {first})",
                           path=out / "table.csv",
                           fix="see the error column; --allow-failed or sweep.allow_failed: true keeps the others")


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj
