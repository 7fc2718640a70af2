"""Which limits a GP that conditions on every row: the hyper-parameters' rows, their fit's compute cap, or the
inducing points?

On a built dataset, SubSamp64 features (the default selected cell's reducer, fitted on the fitting rows), the ARD
Matern GP fitted as the sweep fits it (seed 0) on h seeded fitting rows (subsample seed s; s = 0 is the sweep's
own subsample) with its marginal likelihood capped at e full-size evaluations, then conditioned on every fitting
row (:meth:`GaussianProcess.condition`) through m inducing points: the h rows plus seeded others (m > h), or a
seeded subset of them (m < h). ``--split test`` fits on the training courses and scores the test course;
``--split A`` (a training course) fits on the other training courses and scores that one, so that a setting can
be chosen without the test course. Prints and writes each combination's RMSE, its ratio to the dataset's truth
floor (test only) and the CPU seconds of the fit and of the conditioning.

    .venv/bin/python benchmarks/bench_gp_inducing.py DATASET [--split test|COURSE] [--hyper 2000,3000]
        [--evals 8,20] [--seeds 0,1] [--inducing 2000] [--json OUT]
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


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--split", default="test", help="test, or a training course scored after fitting on the others")
    ap.add_argument("--hyper", default="2000,4000", help="rows of the marginal-likelihood fit")
    ap.add_argument("--evals", default="8", help="the fit's compute cap, full-size evaluations (the sweep: 8 "
                                                 "per tuning fit, sweep.gp_final_evals in the final fit)")
    ap.add_argument("--seeds", default="0", help="seeds of the fitting rows' subsample")
    ap.add_argument("--inducing", default="2000,4000", help="inducing points")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    ds = load_dataset(args.dataset)
    train = ds.subset(ds.train_mask)
    if args.split == "test":
        fit, score, floor = train, ds.subset(ds.test_mask), recorded_floor(ds.info)["test"]
    else:
        if args.split not in set(train.course.tolist()):
            ap.error(f"--split {args.split!r} is neither 'test' nor a training course ({sorted(set(train.course))})")
        fit, score, floor = train.subset(train.course != args.split), train.subset(train.course == args.split), None
    red, scaler, Z = fit_features("SubSamp64", fit.X, n_scan=fit.n_scan, seed=0)
    Zt = scaler.transform(red.transform(score.X))
    y, yt, w = target(fit.y), target(score.y), fit.weight
    n = len(y)
    out: list[dict[str, Any]] = []
    with threadpool_limits(limits=1):
        for seed in _ints(args.seeds):
            for h in _ints(args.hyper):
                rows = subsample(np.arange(n, dtype=np.int64), h, seed)
                rest = np.setdiff1d(np.arange(n), rows)
                for evals in (float(v) for v in args.evals.split(",")):
                    t0 = time.process_time()
                    hyper = GaussianProcess(kernel="matern32", ard=True, random_state=0, max_evals_full=evals).fit(
                        Z[rows], y[rows], w[rows])
                    fit_s = time.process_time() - t0
                    for m in _ints(args.inducing):
                        if m >= h:
                            more = np.random.default_rng(1).choice(rest, min(m - h, rest.size), replace=False)
                            points = np.sort(np.concatenate([rows, more]))
                        else:
                            points = np.sort(np.random.default_rng(2).choice(rows, m, replace=False))
                        gp = GaussianProcess(kernel="matern32", ard=True).fit_fixed(
                            Z[points], y[points], w[points], lengthscale=hyper.lengthscale_,
                            signal_var=hyper.signal_var_, noise_var=hyper.noise_var_, y_mean=hyper.y_mean_,
                            y_scale=hyper.y_scale_)
                        t0 = time.process_time()
                        gp.condition(Z, y, w)
                        cond_s = time.process_time() - t0
                        err = rmse(yt, gp.predict(Zt))
                        out.append({"split": args.split, "seed": seed, "hyper_rows": h, "evals": evals,
                                    "inducing": m, "n_fit": n, "rmse": err, "x_floor": err / floor if floor else None,
                                    "lml": hyper.log_marginal_likelihood_value_, "fit_cpu_s": fit_s,
                                    "condition_cpu_s": cond_s})
                        print(json.dumps(out[-1]), flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
