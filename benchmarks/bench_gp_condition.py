"""What conditioning a fitted GP on every training row costs: :meth:`GaussianProcess.condition` at the sweep's sizes.

For n training rows (the default dataset's 4,306 and the 30- and 100-minute datasets' 12,968 and 43,486), d features
(16, 64, 363: SubSamp16, SubSamp64, FullScan plus scalars) and m = 2,000 rows for the hyper-parameters, times on one
thread (process CPU seconds, which the machine's other load does not inflate as much as wall time):

- ``exact_m``: the exact posterior on the m rows (what the capped final fit factors; the baseline),
- ``projected``: the projected posterior on all n rows through the m as inducing points (mean only, as the sweep
  scores it), and ``std_factor``: the std's factor the exporter then needs (:func:`_gp_sparse.std_factor`),
- ``exact_n``: the exact posterior on all n rows, where n <= ``--exact-max`` (the alternative to the projection).

Synthetic smooth data; the hyper-parameters are fixed (Matern 3/2, ARD lengthscales 3 per standardised feature),
so only the conditioning is timed.

    .venv/bin/python benchmarks/bench_gp_condition.py [--rows 4306,12968,43486] [--features 16,64,363] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from ladpipe.learn.gp import GaussianProcess


def _cpu(fn: Callable[[], Any]) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def measure(n: int, d: int, m: int, exact_max: int) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    X = rng.standard_normal((n, d))
    y = np.sin(X[:, 0]) + 0.5 * np.tanh(X[:, 1:4].sum(1)) + 0.05 * rng.standard_normal(n)
    hyper = {"lengthscale": np.full(d, 3.0), "signal_var": 1.0, "noise_var": 0.01, "y_mean": 0.0, "y_scale": 1.0}
    sub = np.sort(rng.choice(n, m, replace=False))
    gp = GaussianProcess(kernel="matern32", ard=True)
    out: dict[str, Any] = {"n": n, "d": d, "m": m}
    out["exact_m_cpu_s"] = _cpu(lambda: gp.fit_fixed(X[sub], y[sub], **hyper))
    out["projected_cpu_s"] = _cpu(lambda: gp.condition(X, y))
    out["std_factor_cpu_s"] = _cpu(lambda: gp.L_)
    if n <= exact_max:
        out["exact_n_cpu_s"] = _cpu(lambda: GaussianProcess(kernel="matern32", ard=True).fit_fixed(X, y, **hyper))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", default="4306,12968,43486")
    ap.add_argument("--features", default="16,64,363")
    ap.add_argument("--inducing", type=int, default=2000)
    ap.add_argument("--exact-max", type=int, default=13000)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    results = []
    with threadpool_limits(limits=1):
        for n in (int(v) for v in args.rows.split(",")):
            for d in (int(v) for v in args.features.split(",")):
                r = measure(n, d, args.inducing, args.exact_max)
                results.append(r)
                print(json.dumps(r), flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
