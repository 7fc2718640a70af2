"""Dask worker preload for tests/learn/test_dask.py: registers ``SlowOnce``, a reducer that stalls once.

The first fit in any worker claims ``$LADPIPE_TEST_KILL_MARKER`` (writes its pid there) and sleeps, so the test
knows which worker process to kill mid-cell; every later fit (the retry elsewhere) is an ordinary FullScan.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from ladpipe.learn.reducers import FullScan
from ladpipe.learn.registry import REDUCERS


class SlowOnce(FullScan):
    def fit(self, X: Any, y: object = None) -> SlowOnce:
        marker = Path(os.environ["LADPIPE_TEST_KILL_MARKER"])
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            super().fit(X, y)
            return self
        os.write(fd, str(os.getpid()).encode())
        os.close(fd)
        time.sleep(120)  # killed long before this ends
        raise RuntimeError("SlowOnce was not killed")


REDUCERS["SlowOnce"] = lambda n_scan, seed: SlowOnce(n_scan=n_scan)
