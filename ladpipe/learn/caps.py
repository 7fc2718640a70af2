"""What the row caps cost: each capped model's best cell against a fit on more of the training rows.

A model whose final fit is fitted on a seeded subsample of the training rows (:meth:`SweepParams.fit_cap`: by
default the GPs, SVRs and the forest, ``ModelSpec.max_train``; ``sweep.fit_max_train`` overrides it) is refit, for
its cell with the lowest CV RMSE (the training courses decide, as for the shipped cell), on ``cap_check_rows`` rows
(every training row when there are fewer) with the cell's hyper-parameters, and both fits are scored on the test
course. A GP keeps the capped fit's kernel hyper-parameters and conditions exactly on the larger set
(:meth:`ladpipe.learn.gp.GaussianProcess.fit_fixed`): optimising its marginal likelihood at that size is the cost
the cap avoids. What the cell shipped is compared, so for a GP whose posterior already conditions on every row
through its capped rows as inducing points (``sweep.gp_condition_all``), the difference is what the hyper-parameter
cap and the projection cost together against exact conditioning. The report states it beside the caps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from sklearn.pipeline import Pipeline

from ladpipe.dataset.model import Dataset
from ladpipe.learn.cell import fit_features, fit_pipeline, subsample, target
from ladpipe.learn.config import SweepParams
from ladpipe.learn.evaluate import rmse
from ladpipe.learn.models import MODELS

__all__ = ["cap_cost", "capped_cells"]


def capped_cells(docs: list[dict[str, Any]], n_train: int, params: SweepParams) -> dict[str, dict[str, Any]]:
    """Per capped model (its final fit saw fewer than ``n_train`` rows), the finished cell with the lowest CV RMSE."""
    best: dict[str, dict[str, Any]] = {}
    for doc in docs:
        model = str(doc.get("model"))
        cap = params.fit_cap(model) if model in MODELS else None
        cv = (doc.get("metrics") or {}).get("cv_rmse")
        if doc.get("status") != "ok" or cap is None or cap >= n_train or not isinstance(cv, int | float):
            continue
        if model not in best or cv < best[model]["metrics"]["cv_rmse"]:
            best[model] = doc
    return best


def _gp_more_rows(doc: dict[str, Any], X: Any, y: Any, w: Any, rows: Any, *, n_scan: int, seed: int,
                  cache_dir: Path | None) -> Pipeline:
    """The cell's reduce -> scale (fitted on every row of ``X``, as in its final fit) -> its GP's capped-fit
    hyper-parameters (``doc["fitted"]["gp"]``) conditioned on ``rows``."""
    from ladpipe.learn.gp import GaussianProcess

    hyper = doc["fitted"]["gp"]
    params = doc["fitted"]["model_params"]
    red, scaler, Z = fit_features(doc["reducer"], X, n_scan=n_scan, seed=seed, cache_dir=cache_dir)
    gp = GaussianProcess(kernel=params["kernel"], ard=params["ard"])
    gp.fit_fixed(Z[rows], y[rows], w[rows], lengthscale=hyper["lengthscale"], signal_var=hyper["signal_var"],
                 noise_var=hyper["noise_var"], y_mean=hyper["y_mean"], y_scale=hyper["y_scale"])
    return Pipeline([("reduce", red), ("scale", scaler), ("model", gp)])


def cap_cost(dataset: Dataset, doc: dict[str, Any], params: SweepParams, cache_dir: Path | None = None
             ) -> dict[str, Any]:
    """One capped cell's test RMSE as shipped (``test_rmse_capped``: fitted on its cap, conditioned on
    ``rows_conditioned`` rows) and fitted on ``params.cap_check_rows`` rows (all when fewer; a GP conditioned exactly
    on them at the shipped hyper-parameters): ``test_rmse_more``; ``delta`` is shipped minus more."""
    model = doc["model"]
    train = dataset.subset(dataset.train_mask)
    test = dataset.subset(dataset.test_mask)
    n = int(train.X.shape[0])
    capped_rows = int(params.fit_cap(model) or n)
    more = min(n, params.cap_check_rows)
    gp = (doc.get("fitted") or {}).get("gp") or {}
    out: dict[str, Any] = {"cell": doc["cell"], "rows_capped": capped_rows, "rows_more": more, "n_train": n,
                           # the rows the shipped fit's posterior conditions on, and whether through inducing points
                           "rows_conditioned": int(gp.get("n_conditioned", capped_rows)),
                           "sparse": bool(gp.get("sparse", False)),
                           "test_rmse_capped": (doc.get("metrics") or {}).get("test_rmse")}
    if gp:  # its inducing points: its X_train_ (gp_inducing of the capped rows, or all of them)
        out["inducing"] = int(gp.get("n_train", capped_rows))
    if more <= capped_rows or test.X.shape[0] == 0:
        return {**out, "test_rmse_more": out["test_rmse_capped"], "delta": 0.0}
    if "gp" in (doc.get("fitted") or {}):
        rows = subsample(np.arange(n, dtype=np.int64), more, params.seed)
        pipe = _gp_more_rows(doc, train.X, target(train.y), train.weight, rows, n_scan=train.n_scan,
                             seed=params.seed, cache_dir=cache_dir)
    else:
        pipe = fit_pipeline(doc["reducer"], model, doc.get("hyper") or {}, train.X, train.y, w=train.weight,
                            n_scan=train.n_scan, seed=params.seed, cache_dir=cache_dir, max_train=more)
    y = target(test.y)
    pred = np.asarray(pipe.predict(test.X), dtype=np.float64).reshape(y.shape)
    value = rmse(y, pred)
    capped = out["test_rmse_capped"]
    return {**out, "test_rmse_more": value,
            "delta": None if not isinstance(capped, int | float) else float(capped) - value}
