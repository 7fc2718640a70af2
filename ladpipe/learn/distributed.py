"""Run the sweep's cells on a Dask cluster with ``distributed`` (the optional ``ladpipe[dask]`` extra).

The transport (:func:`connect`, :func:`check_workers`, :func:`share`, :func:`run_tasks`) and the sweep's use of
it (:func:`sweep_cells`): the cells' tasks, and their records written here as they come back.

The dataset is sent to the cluster once (:func:`share`) and each task receives its future, so it is serialised
once per sweep, not once per cell. A worker that dies mid-task is the scheduler's business: its tasks
are rescheduled on the remaining workers (``distributed.scheduler.allowed-failures``, 3 by default, before the
task is declared bad), and ``retries`` re-runs a task that raised. Results come back to the caller, which writes
them, so workers need no shared storage with the client.
"""

from __future__ import annotations

import os
import tempfile
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ladpipe.dataset.model import Dataset
from ladpipe.errors import LadpipeError, UsageError
from ladpipe.io import atomic_path, write_json
from ladpipe.learn.cache import code_version
from ladpipe.learn.cell import cell_name, cell_record, warm_reducer
from ladpipe.learn.config import SweepParams

if TYPE_CHECKING:
    from distributed import Client, Future

__all__ = ["CONNECT_TIMEOUT", "DaskTask", "SchedulerLostError", "check_workers", "connect", "run_tasks", "share",
           "sweep_cells"]

#: Seconds to wait for the scheduler before giving up with a clear error.
CONNECT_TIMEOUT = 5.0

#: One task: a unique key, the function (called as ``fn(shared, *args)``) and its other arguments.
DaskTask = tuple[str, Callable[..., Any], tuple[Any, ...]]


class SchedulerLostError(LadpipeError):
    """The scheduler went away mid-sweep (finished cells are kept)."""


def connect(address: str, timeout: float = CONNECT_TIMEOUT) -> Client:
    """A client of the scheduler at ``address``, or a one-line :class:`UsageError` if it cannot be reached."""
    try:
        from distributed import Client
    except ImportError as err:
        raise UsageError("--executor dask needs dask.distributed", fix="pip install 'ladpipe[dask]'") from err
    try:
        return Client(address, timeout=timeout, set_as_default=False)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError, ValueError) as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise UsageError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s: {first}",
                         fix="start `dask scheduler` and `dask worker ADDRESS`, or check the address") from err


def _same(obj: Any) -> Any:
    return obj


def check_workers(client: Client, expected: Callable[[], str], *, timeout: float = CONNECT_TIMEOUT) -> int:
    """Wait for a worker, then check every worker computes ``expected()`` as here (same code); returns how many.

    A worker running other ladpipe or library versions would write results under this code version's cache
    keys, so it is refused.
    """
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError as err:
        raise UsageError(f"no Dask worker joined the scheduler within {timeout:g} s",
                         fix="start workers with `dask worker SCHEDULER_ADDRESS --nthreads 1`") from err
    here = expected()
    theirs = client.run(expected)
    odd = sorted(addr for addr, value in theirs.items() if value != here)
    if odd:
        raise UsageError(f"Dask worker(s) {', '.join(odd)} run other ladpipe code or library versions",
                         fix="install the same ladpipe and libraries on every worker")
    return len(theirs)


def share(client: Client, obj: Any) -> Future[Any]:
    """Send ``obj`` to the cluster once; tasks take the returned future and workers copy it from each other.

    Not ``client.scatter(obj, broadcast=True)``: the scheduler's active memory manager drops the extra
    replicas as their waiting tasks finish, and scattered data cannot be recomputed, so killing the worker that
    holds the last copy cancelled the whole sweep ("already forgotten"; measured in tests/learn/test_dask.py).
    As a task's argument, ``obj`` is serialised once and kept by the scheduler, which recomputes it on another
    worker when the last copy is lost.
    """
    key = f"ladpipe-shared-{type(obj).__name__}-{uuid.uuid4().hex}"
    try:
        return client.submit(_same, obj, key=key, pure=False)
    except (OSError, TimeoutError) as err:
        raise SchedulerLostError(f"lost the Dask scheduler while sending the dataset: {err}",
                                 fix="check the scheduler and rerun") from err


def run_tasks(client: Client, shared: Future[Any], tasks: Sequence[DaskTask], *, retries: int = 2
              ) -> Iterator[tuple[str, Any]]:
    """Run ``tasks`` as ``fn(shared, *args)`` and yield ``(key, result)`` as each one finishes.

    ``shared`` is a future from :func:`share`. A task that killed workers too often (``KilledWorker``) yields
    the exception instead of a result, so one poisonous cell cannot lose the sweep; other task exceptions
    propagate after ``retries`` re-runs.
    """
    if not tasks:
        return
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    futures = {client.submit(fn, shared, *args, key=key, retries=retries, pure=False): key
               for key, fn, args in tasks}
    try:
        for future in as_completed(futures, loop=client.loop):  # type: ignore[no-untyped-call]
            key = futures[future]
            try:
                yield key, future.result()
            except KilledWorker as err:
                yield key, err
    except (OSError, TimeoutError, CancelledError) as err:
        raise SchedulerLostError(f"the Dask sweep was interrupted (scheduler gone or tasks cancelled): {err}",
                                 fix="finished cells are kept: rerun to resume") from err
    finally:
        for future in futures:
            future.release()  # type: ignore[no-untyped-call]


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
        doc = cell_record(dataset, reducer, model, params=params, key=key, cache_dir=_worker_cache(cache_dir),
                          pred_path=pred_path)
        return doc, (pred_path.read_bytes() if pred_path.exists() else None)


def _code_version() -> str:
    return code_version()


def _remote_warm(dataset: Dataset, reducer: str, params: SweepParams, cache_dir: Path) -> str:
    """A Dask task: :func:`~ladpipe.learn.cell.warm_reducer` into the worker's cache."""
    return warm_reducer(dataset, reducer, params, _worker_cache(cache_dir))


def _save_remote(cells_dir: Path, doc: dict[str, Any], pred: bytes | None) -> None:
    """Write a remote cell's predictions, then its record (the record's presence means the cell is done)."""
    if pred is not None:
        with atomic_path(cells_dir / f"{doc['cell']}.pred.npz") as tmp:
            tmp.write_bytes(pred)
    write_json(cells_dir / f"{doc['cell']}.json", doc)


def _killed_doc(reducer: str, model: str, key: str, err: BaseException) -> dict[str, Any]:
    return {"cell": cell_name(reducer, model), "reducer": reducer, "model": model, "key": key, "status": "error",
            "error": f"the cell killed its Dask workers: {str(err).splitlines()[0] if str(err) else err!r}"}


def sweep_cells(dataset: Dataset, todo: list[tuple[str, str, str]], warm: list[str], *, params: SweepParams,
                cells_dir: Path, cache_dir: Path, scheduler: str, connect_timeout: float
                ) -> Iterator[dict[str, Any] | str]:
    """Warm the expensive reducers, then run the ``(reducer, model, key)`` cells ``todo`` on the cluster at
    ``scheduler``, writing each record (and its predictions) under ``cells_dir`` as it comes back; yields each
    warmed name / cell record."""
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
