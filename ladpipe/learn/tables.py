"""What a sweep shows and chooses: the names it runs, its tables and the cell it selects.

:func:`write_tables` turns the cell records into ``table.csv``, ``table.json`` and ``metrics.json`` (the DVC
metrics: the selected cell, chosen on the training courses only by :func:`selection_rule`, the baseline, the test
course's hindsight best, and their RMSEs against the floor the dataset recorded, :func:`recorded_floor`).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.dataset.model import Dataset
from ladpipe.errors import UsageError
from ladpipe.io import atomic_path, write_json
from ladpipe.learn.cache import code_version, dataset_digest
from ladpipe.learn.cell import cell_name
from ladpipe.learn.config import SweepParams
from ladpipe.learn.errors import CellsFailedError
from ladpipe.learn.evaluate import relative_improvement
from ladpipe.learn.models import MODELS
from ladpipe.learn.tuning import time_cap_bound

__all__ = ["budget_given", "check_failed", "recorded_floor", "row_caps", "select_names", "selection_rule",
           "write_tables"]


def select_names(spec: str | Sequence[str] | None, known: Iterable[str], kind: str,
                 default: Sequence[str] | None = None) -> list[str]:
    """Names from a comma-separated string or list (None = ``default``, else all), in registry order, unknown ones
    refused."""
    known = list(known)
    if spec is None:
        return list(default) if default is not None else known
    wanted = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else list(spec)
    wanted = [w for w in wanted if w]
    bad = [w for w in wanted if w not in known]
    if bad or not wanted:
        raise UsageError(f"unknown {kind} name(s): {', '.join(bad) or '(none given)'}",
                         fix=f"choose from {', '.join(known)}")
    return [k for k in known if k in wanted]


def _test_rmse(doc: dict[str, Any]) -> float:
    value = (doc.get("metrics") or {}).get("test_rmse")
    return float(value) if isinstance(value, int | float) else float("nan")


def _cv_rmse(doc: dict[str, Any]) -> float:
    value = (doc.get("metrics") or {}).get("cv_rmse")
    return float(value) if isinstance(value, int | float) else float("nan")


def _ratio(value: Any, floor: float | None) -> float | None:
    """``value / floor``, or None where either is missing."""
    if not isinstance(value, int | float) or not floor or not np.isfinite(value):
        return None
    return float(value) / floor


def _mapping(value: Any) -> dict[str, Any]:
    return value if isinstance(value, dict) else {}


def recorded_floor(info: dict[str, Any]) -> dict[str, Any]:
    """The RMSE a perfect model would reach, per split, as the dataset's ``info.json`` records it (measured by
    :func:`ladpipe.dataset.floor.measured_floor` when the dataset was built), and which floor it is.

    ``floor.truth_rmse`` (the simulator's true function on the dataset's own rows) where the dataset measured it,
    else ``floor.noise_std``, else the older ``noise_floor`` (the sessions' noise setting); a dataset with none
    (real recordings) gives nulls. Returns ``{"test", "train", "kind", "source", "noise_std"}`` (the last: the
    test noise std whichever kind is used, for the report's context).
    """
    floor = _mapping(info.get("floor"))
    old = _mapping(info.get("noise_floor"))
    found = {kind: (_number(_mapping(floor.get(kind)).get("test")), _number(_mapping(floor.get(kind)).get("train")))
             for kind in ("truth_rmse", "noise_std")}
    if found["noise_std"][0] is None:
        found["noise_std"] = (_number(old.get("rmse_test")), _number(old.get("rmse_train")))
    for kind in ("truth_rmse", "noise_std"):
        test, train = found[kind]
        if test is not None:
            source = floor.get("source") if floor else old.get("source")
            return {"test": test, "train": train, "kind": kind, "source": source, "noise_std": found["noise_std"][0]}
    return {"test": None, "train": None, "kind": None, "source": None, "noise_std": None}


def _number(value: Any) -> float | None:
    """A positive finite number, else None."""
    ok = isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value) and value > 0
    return float(value) if ok else None


def selection_rule(params: SweepParams) -> str:
    """How the shipped cell is chosen, in words: the lowest CV RMSE (the tuning objective), on the training
    courses only, never the test course; ties go to the earlier cell in registry order."""
    return f"lowest cv_rmse ({params.folds} {params.n_folds}-fold CV on the training courses only)"


def _row(doc: dict[str, Any], base: float, fullscan: dict[str, float], tracks: list[str],
         floor: dict[str, Any]) -> dict[str, Any]:
    metrics = doc.get("metrics") or {}
    tuning = doc.get("tuning") or {}
    ci = metrics.get("test_rmse_ci") or [None, None]
    value = _test_rmse(doc)
    row: dict[str, Any] = {
        "cell": doc["cell"], "reducer": doc["reducer"], "model": doc["model"], "status": doc.get("status"),
        "test_rmse": value if np.isfinite(value) else None, "test_rmse_ci_low": ci[0], "test_rmse_ci_high": ci[1],
        "test_over_floor": _ratio(value, floor["test"]),
        "test_rmse_help": metrics.get("test_rmse_help"),
        **{f"test_rmse_{t}": (metrics.get("test_rmse_by_track") or {}).get(t) for t in tracks},
        "cv_rmse": metrics.get("cv_rmse"), "loco_rmse": (metrics.get("loco_rmse") or {}).get("mean"),
        "rel_baseline": relative_improvement(value, base),
        "rel_fullscan": relative_improvement(value, fullscan.get(doc["model"], float("nan"))),
        "trials_run": tuning.get("trials_run"), "trials_given": tuning.get("trials_given"),
        "tune_seconds_used": tuning.get("seconds_used"), "tune_seconds_given": tuning.get("seconds_given"),
        "time_capped": time_cap_bound(tuning) if tuning else None,
        "seconds_total": (doc.get("seconds") or {}).get("total"),
        "hyper": json.dumps(doc.get("hyper") or {}, sort_keys=True), "error": doc.get("error", ""),
    }
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}


def _summary(doc: dict[str, Any] | None, floor: dict[str, Any], **label: Any) -> dict[str, Any] | None:
    if doc is None:
        return None
    m = doc.get("metrics") or {}
    out = {"cell": doc["cell"], "reducer": doc["reducer"], "model": doc["model"], **label,
           "cv_rmse": m.get("cv_rmse"), "loco_rmse": (m.get("loco_rmse") or {}).get("mean"),
           "test_rmse": m.get("test_rmse"), "test_rmse_ci": m.get("test_rmse_ci"),
           "test_rmse_by_session": m.get("test_rmse_by_session"),
           "test_over_floor": _ratio(m.get("test_rmse"), floor["test"])}
    if m.get("test_rmse_training_delay") is not None:  # test sessions paired along their own delay paths
        out["test_rmse_training_delay"] = m["test_rmse_training_delay"]
    return out


def row_caps(params: SweepParams) -> dict[str, dict[str, int | None]]:
    """Each model's row caps: final fit (:meth:`SweepParams.fit_cap`), tuning folds and leave-one-course-out
    fits (``tune_max_train``); None = every training row."""
    return {name: {"fit": params.fit_cap(name), "tune": params.tune_max_train, "loco": params.loco_cap(name)}
            for name in MODELS}


def budget_given(params: SweepParams) -> dict[str, str]:
    """What each model was given per cell, in words (the report prints it): tuning method, trials or likelihood
    evaluations, folds, the work bound of each tuning fit, and the rows of the final fit."""
    from ladpipe.learn.models import FOREST_TREES, SVR_MAX_ITER, TUNE_FOREST_TREES, TUNE_SVR_MAX_ITER

    folds = f"{params.n_folds} {params.folds} folds of the training courses, each tuning fit on <= " \
            f"{params.tune_max_train:,} rows"
    trials = f"{params.trials} TPE trials ({params.startup_trials} random, median pruning after them) over {folds}"
    out: dict[str, str] = {}
    for name, spec in MODELS.items():
        cap = params.fit_cap(name)
        rows = "all rows" if cap is None else f"<= {cap:,} rows"
        if spec.tuning == "marginal-likelihood":
            text = (f"marginal likelihood, each tuning fit capped at {params.tune_evals(name):g} full-size "
                    f"evaluations; one fit per fold of {folds} for the CV RMSE; final fit on {rows} (capped at "
                    f"{params.final_evals(name):g})")
            if cap is not None and params.gp_condition_all:
                points = "those rows" if params.gp_inducing is None or params.gp_inducing >= cap else (
                    f"{params.gp_inducing:,} of those rows")
                text += f", then conditioned on every row through {points} as inducing points"
        elif not spec.space:
            text = f"nothing to tune; CV over {folds}; final fit on {rows}"
        else:
            text = f"{trials}; final fit on {rows}"
        if spec.kernel_svr:
            text += (f"; libsvm <= {TUNE_SVR_MAX_ITER:,} iterations per tuning fit, <= {SVR_MAX_ITER:,} in the "
                     "final fit")
        if name == "RandomForest":
            text += f"; {TUNE_FOREST_TREES} trees per tuning fit, {FOREST_TREES} in the final fit"
        out[name] = text
    return out


def write_tables(out: Path, docs: list[dict[str, Any]], dataset: Dataset, params: SweepParams, *, ran: int,
                 seconds: float, cap_costs: dict[str, dict[str, Any]] | None = None) -> Path:
    """Write ``table.csv``, ``table.json`` and ``metrics.json`` from the cell records; returns the CSV path.

    ``selected`` is the cell ``ladpipe train`` ships, chosen by :func:`selection_rule` on the training courses;
    ``hindsight_best`` is the cell with the lowest test RMSE, for reference only: choosing it would let the test
    course pick the model and bias every figure reported on it.
    """
    ok = [d for d in docs if d.get("status") == "ok"]
    scored = [d for d in ok if np.isfinite(_test_rmse(d))]
    by_cell = {d["cell"]: d for d in ok}
    floor = recorded_floor(dataset.info)
    baseline = by_cell.get(cell_name(params.baseline_reducer, params.baseline_model))
    base = _test_rmse(baseline) if baseline else float("nan")
    fullscan = {d["model"]: _test_rmse(d) for d in scored if d["reducer"] == "FullScan"}
    tracks = sorted({t for d in scored for t in ((d.get("metrics") or {}).get("test_rmse_by_track") or {})})
    rows = [_row(d, base, fullscan, tracks, floor) for d in docs]
    selected = min((d for d in ok if np.isfinite(_cv_rmse(d))), key=_cv_rmse, default=None)
    hindsight = min(scored, key=_test_rmse, default=None)
    failed = [d["cell"] for d in docs if d.get("status") != "ok"]
    metrics = {
        "selected": _summary(selected, floor), "chosen_by": selection_rule(params) if selected else None,
        "baseline": _summary(baseline, floor),
        "selected_vs_baseline": relative_improvement(_test_rmse(selected), base) if selected else None,
        "hindsight_best": _summary(hindsight, floor, hindsight=True),
        "floor_rmse": floor["test"], "floor_kind": floor["kind"], "floor_rmse_train": floor["train"],
        "cells": len(docs), "cells_ok": len(ok), "cells_failed": len(failed), "failed_cells": failed,
        # a cell whose time cap bound may give another result on another run (see ladpipe.learn.tuning)
        "cells_time_capped": sum(1 for d in ok if time_cap_bound(d.get("tuning") or {})),
        # per capped model, its best cell's test RMSE at the cap and on more rows (ladpipe.learn.caps)
        "cap_cost": cap_costs or {},
    }
    meta = {"params": params.budget_key(), "dataset_hash": dataset_digest(dataset), "code_version": code_version(),
            "models": {name: {"tuning": spec.tuning, "max_train": params.fit_cap(name), "note": spec.note}
                       for name, spec in MODELS.items()},
            "row_caps": row_caps(params), "given": budget_given(params), "n_train": int(dataset.train_mask.sum()),
            "gp_final_fit": {"condition_all": params.gp_condition_all, "inducing": params.gp_inducing,
                             "evals": params.gp_final_evals},
            "floor": floor,
            "ran_this_time": ran, "seconds_this_time": seconds, "metrics": metrics}
    write_json(out / "table.json", _clean({"meta": meta, "rows": rows}))
    write_json(out / "metrics.json", _clean(metrics))
    csv_path = out / "table.csv"
    with atomic_path(csv_path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["cell"], lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return csv_path


def check_failed(out: Path, docs: list[dict[str, Any]]) -> None:
    """Raise :class:`CellsFailedError` naming every failed cell (and the first error) if any failed."""
    failed = [d for d in docs if d.get("status") != "ok"]
    if not failed:
        return
    first = str(failed[0].get("error") or "no error recorded").splitlines()[0][:160]
    names = ", ".join(d["cell"] for d in failed)
    raise CellsFailedError(f"{len(failed)} of {len(docs)} cells failed: {names} (first: {first})",
                           path=out / "table.csv",
                           fix="see the error column; --allow-failed or sweep.allow_failed: true keeps the others")


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clean(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj
