"""Benchmark the sweep on a 2-worker Dask LocalCluster (loopback) against the local executor, in one run.

A synthetic dataset (no simulation), a reduced grid (default 2 reducers x 2 models = 4 cells), each executor
writing to its own fresh folder so no cell is reused. Cluster start-up is timed apart from the sweep; each
parallel executor also runs a second time on its live workers ("warm", no import cost).

    .venv/bin/python benchmarks/bench_dask.py            # 4 cells, 4 x 600 rows
    .venv/bin/python benchmarks/bench_dask.py --quick    # 4 cells, 4 x 200 rows
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ladpipe.dataset.model import Dataset  # noqa: E402
from ladpipe.learn.config import SweepParams  # noqa: E402
from ladpipe.learn.sweep import sweep_dataset  # noqa: E402

TIMING = {"seconds_total", "tune_seconds_used"}


def synthetic(n_per_session: int, n_scan: int = 90, seed: int = 0) -> Dataset:
    """Two training courses and a two-track test course; the target is a smooth function of the scan."""
    rng = np.random.default_rng(seed)
    sessions = [("train-A", "A", "train", ""), ("train-B", "B", "train", ""),
                ("test-C-track1", "C", "test", "track1"), ("test-C-track2", "C", "test", "track2")]
    n = n_per_session * len(sessions)
    t = np.arange(n_per_session)
    angles = np.linspace(0, 2 * np.pi, n_scan, endpoint=False)
    X = np.vstack([np.hstack([1 + 0.5 * np.sin(angles[None, :] + rng.uniform(0, 6) + 0.05 * t[:, None]),
                              rng.normal(size=(t.size, 2))]) for _ in sessions])
    y = np.sin(2 * X[:, 0]) + 0.5 * X[:, -1] + 0.05 * rng.normal(size=n)

    def col(i: int) -> np.ndarray:
        return np.repeat([s[i] for s in sessions], n_per_session)

    return Dataset(X=X, y=y.reshape(-1, 1), weight=np.ones(n), split=col(2), session=col(0), course=col(1),
                   track=col(3), lap=np.full(n, -1, dtype=np.int64),
                   t_ns=np.tile(t * 250_000_000, len(sessions)).astype(np.int64), help=np.zeros(n, dtype=bool),
                   feature_names=(*(f"scan_{i:03d}" for i in range(n_scan)), "gaze_yaw", "user_ang"),
                   target_names=("assist_ang",), n_scan=n_scan, info={"rate_hz": 4.0})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--reducers", default="SubSamp16,PCA90")
    ap.add_argument("--models", default="Ridge,GradBoost")
    args = ap.parse_args()
    from distributed import LocalCluster

    ds = synthetic(200 if args.quick else 600)
    params = SweepParams(trials=4, seconds=60.0, trial_seconds=60.0, bootstrap=100, startup_trials=2,
                         baseline_reducer="SubSamp16", baseline_model="Ridge")
    reducers, models = args.reducers.split(","), args.models.split(",")
    times: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="bench-dask-") as tmp:
        out = Path(tmp)
        for name, jobs in (("local_jobs1", 1), ("local_jobs2", 2), ("local_jobs2_warm", 2)):
            t0 = time.perf_counter()  # the warm rerun reuses loky's live worker processes
            sweep_dataset(ds, out / name, params, reducers, models, jobs=jobs, progress=False)
            times[name] = time.perf_counter() - t0
        t0 = time.perf_counter()
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None) as cluster:  # type: ignore[no-untyped-call]
            times["dask_cluster_start"] = time.perf_counter() - t0
            for name in ("dask", "dask_warm"):  # the first run pays the workers' imports
                t0 = time.perf_counter()
                sweep_dataset(ds, out / name, params, reducers, models, executor="dask",
                              scheduler=cluster.scheduler_address, progress=False)
                times[name] = time.perf_counter() - t0
        rows = {k: [{c: v for c, v in r.items() if c not in TIMING}
                    for r in json.loads((out / k / "table.json").read_text())["rows"]]
                for k in ("local_jobs1", "dask")}
    report = {"cells": len(reducers) * len(models), "rows": ds.X.shape[0], "seconds": times,
              "dask_over_local_jobs1": times["dask"] / times["local_jobs1"],
              "dask_warm_over_local_jobs1": times["dask_warm"] / times["local_jobs1"],
              "dask_warm_over_local_jobs2_warm": times["dask_warm"] / times["local_jobs2_warm"],
              "tables_identical": rows["local_jobs1"] == rows["dask"]}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
