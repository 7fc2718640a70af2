"""Which limits a GP that conditions on every row: the hyper-parameters' rows or the inducing points?

On a built dataset, SubSamp64 features (the default selected cell's reducer, fitted on the training rows), the ARD
Matern GP fitted as the sweep fits it (``max_evals_full`` 8, seed 0) on h seeded training rows (the sweep's own
subsample for h = the cap), then conditioned on every training row (:meth:`GaussianProcess.condition`) through m
inducing points: the h rows plus seeded others (m > h), or a seeded subset of them (m < h). Prints and writes each
pair's test RMSE, its ratio to the dataset's truth floor and the CPU seconds of the fit and of the conditioning.

    .venv/bin/python benchmarks/bench_gp_inducing.py DATASET [--hyper 2000,4000] [--inducing 2000,4000] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from ladpipe.dataset.load import load_dataset
from ladpipe.learn.cell import fit_features, subsample, target
from ladpipe.learn.evaluate import rmse
from ladpipe.learn.gp import GaussianProcess
from ladpipe.learn.tables import recorded_floor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--hyper", default="2000,4000", help="rows of the marginal-likelihood fit")
    ap.add_argument("--inducing", default="2000,4000", help="inducing points")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    ds = load_dataset(args.dataset)
    floor = recorded_floor(ds.info)["test"]
    train, test = ds.subset(ds.train_mask), ds.subset(ds.test_mask)
    red, scaler, Z = fit_features("SubSamp64", train.X, n_scan=train.n_scan, seed=0)
    Zt = scaler.transform(red.transform(test.X))
    y, yt, w = target(train.y), target(test.y), train.weight
    n = len(y)
    out: list[dict[str, Any]] = []
    with threadpool_limits(limits=1):
        for h in (int(v) for v in args.hyper.split(",")):
            rows = subsample(np.arange(n, dtype=np.int64), h, 0)
            t0 = time.process_time()
            hyper = GaussianProcess(kernel="matern32", ard=True, random_state=0, max_evals_full=8.0).fit(
                Z[rows], y[rows], w[rows])
            fit_s = time.process_time() - t0
            for m in (int(v) for v in args.inducing.split(",")):
                rest = np.setdiff1d(np.arange(n), rows)
                if m >= h:
                    more = np.random.default_rng(1).choice(rest, m - h, replace=False)
                    points = np.sort(np.concatenate([rows, more]))
                else:
                    points = np.sort(np.random.default_rng(2).choice(rows, m, replace=False))
                gp = GaussianProcess(kernel="matern32", ard=True).fit_fixed(
                    Z[points], y[points], w[points], lengthscale=hyper.lengthscale_, signal_var=hyper.signal_var_,
                    noise_var=hyper.noise_var_, y_mean=hyper.y_mean_, y_scale=hyper.y_scale_)
                t0 = time.process_time()
                gp.condition(Z, y, w)
                cond_s = time.process_time() - t0
                err = rmse(yt, gp.predict(Zt))
                out.append({"hyper_rows": h, "inducing": m, "n_train": n, "test_rmse": err,
                            "x_floor": err / floor if floor else None, "fit_cpu_s": fit_s, "condition_cpu_s": cond_s})
                print(json.dumps(out[-1]), flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
