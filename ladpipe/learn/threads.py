"""One thread per cell: native thread pools (BLAS, OpenMP, torch) limited, including those loaded later.

``threadpoolctl`` only limits libraries that are already loaded, and scikit-learn's OpenMP runtime loads lazily
(the first histogram gradient boosting fit), and unlimited OpenMP on a busy machine spins (see
``benchmarks/results/threads.md``). So the environment variables are set too, and the OpenMP helpers imported
before the limit is applied.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from ladpipe.blas import BLAS_THREAD_VARS

__all__ = ["single_thread"]


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run the block with every native thread pool at one thread."""
    import sklearn.ensemble._hist_gradient_boosting.gradient_boosting  # noqa: F401  loads the OpenMP runtime
    from threadpoolctl import threadpool_limits

    old = {k: os.environ.get(k) for k in BLAS_THREAD_VARS}
    os.environ.update(dict.fromkeys(BLAS_THREAD_VARS, "1"))
    try:
        with threadpool_limits(1):
            yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
