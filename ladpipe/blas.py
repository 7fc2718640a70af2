"""numpy's native thread pools pinned to one thread, before numpy loads: the one place that does it, for the
commands that do no heavy linear algebra and for the runtime on the chair.

OpenBLAS sizes its pool when numpy is imported (a thread per core, which spin a while before they sleep), and
reads the environment only then: so the pin is an environment variable set before that import, and does nothing
once numpy is loaded. A value the caller set is kept. Standard library only, so the command line can call it
before anything loads numpy. (The sweep's per-cell limit on pools already running is
:func:`ladpipe.learn.threads.single_thread`.)
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

__all__ = ["BLAS_THREAD_VARS", "OPENBLAS_ONLY", "pin_blas_threads"]

#: The environment variables that size the thread pools numpy may load (OpenBLAS, OpenMP, MKL).
BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: numpy's OpenBLAS alone, leaving ``OMP_NUM_THREADS`` to the libraries that read it: pyarrow sizes its own
#: thread pool by it, and ingest reads and writes Parquet on that pool.
OPENBLAS_ONLY = ("OPENBLAS_NUM_THREADS",)


def pin_blas_threads(variables: Sequence[str] = BLAS_THREAD_VARS) -> None:
    """One thread for each pool in ``variables`` that the environment does not size already, if numpy has not
    loaded yet (it reads them once, when it loads its BLAS)."""
    if "numpy" not in sys.modules:
        for var in variables:
            os.environ.setdefault(var, "1")
