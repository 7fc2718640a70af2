"""Run the sweep's cells on a Dask cluster with ``distributed`` (the optional ``ladpipe[dask]`` extra).

The dataset is sent to the cluster once (:func:`share`) and each task receives its future, so it is serialised
once per sweep, not once per cell. A worker that dies mid-task is the scheduler's business: its tasks
are rescheduled on the remaining workers (``distributed.scheduler.allowed-failures``, 3 by default, before the
task is declared bad), and ``retries`` re-runs a task that raised. Results come back to the caller, which writes
them, so workers need no shared storage with the client.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from typing import TYPE_CHECKING, Any

from ladpipe.errors import LadpipeError, UsageError

if TYPE_CHECKING:
    from distributed import Client, Future

__all__ = ["CONNECT_TIMEOUT", "DaskTask", "SchedulerLostError", "check_workers", "connect", "run_tasks", "share"]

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
