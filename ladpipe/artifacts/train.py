"""The ``policy`` stage: pick a cell, refit it on all training rows, score it per course and export it.

The protocol is the one the dataset was built with (``protocol``, ``ladpipe train --protocol``, only names its
file; another protocol is refused). The cell comes from, in order: the ``reducer``/``model`` arguments,
``params.yaml``'s ``policy:`` section, the sweep's selected cell (``sweep_dir/metrics.json`` ``selected``, chosen
on the training courses only; the test course's best is never shipped for being best there). The manifest's
``pipeline.model`` names the ``cell`` and how it was chosen (``chosen_by``). Hyper-parameters come from
``policy.hyper``, else the sweep's record of that cell (``sweep_dir/cells/<cell>.json``), else the cell is tuned
again under the sweep's budget.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.artifacts.export import export_policy
from ladpipe.artifacts.provenance import created_utc, git_info, library_versions
from ladpipe.errors import DataError, UsageError
from ladpipe.io import claim, jsonable, read_json
from ladpipe.learn.config import sweep_params
from ladpipe.params import PolicyParams, load_params
from ladpipe.runtime.features import FeatureSpec
from ladpipe.sync.plan import compile_plan

__all__ = ["policy_meta", "train_and_export"]


def _pick_cell(
    reducer: str | None, model: str | None, pp: PolicyParams, sweep_dir: Path
) -> tuple[str, str, str]:
    """The cell to ship and how it was chosen: arguments, then ``policy:`` params, then the sweep's selection
    (``metrics.json`` ``selected``: chosen on the training courses only, never the test course's best)."""
    r = reducer or pp.reducer
    m = model or pp.model
    if reducer and model:
        given = "arguments"
    elif reducer or model:
        given = "arguments + params.yaml policy section"
    else:
        given = "params.yaml policy section"
    if r and m:
        return str(r), str(m), given
    path = sweep_dir / "metrics.json"
    fix = "run `ladpipe sweep`, or pass --reducer and --model, or set policy.reducer/model"
    metrics = read_json(path, fix=fix, missing_ok=True, error=UsageError)
    if metrics is None:
        raise UsageError("no cell chosen and no sweep result to take the selected cell from", path=path, fix=fix)
    selected = (metrics.get("selected") or {}) if isinstance(metrics, dict) else {}
    if not selected.get("reducer") or not selected.get("model"):
        raise UsageError(
            "the sweep has no selected cell (no cell with a cross-validation RMSE, or an older sweep)",
            path=path,
            fix="rerun `ladpipe sweep`, or pass --reducer and --model",
        )
    rule = f"sweep selection, {metrics.get('chosen_by') or 'training courses only'} ({path})"
    if r or m:
        rule = f"{'reducer' if r else 'model'} from {given}, the rest from the {rule}"
    return str(r or selected["reducer"]), str(m or selected["model"]), rule


def _sweep_hyper(sweep_dir: Path, reducer: str, model: str) -> dict[str, Any] | None:
    path = sweep_dir / "cells" / f"{reducer}__{model}.json"
    try:
        doc = read_json(path, fix="rerun `ladpipe sweep`", missing_ok=True)
    except DataError:  # a record that cannot be read counts as none: the cell is tuned again
        return None
    if not isinstance(doc, dict):
        return None
    hyper = doc.get("hyper") if doc.get("status", "ok") == "ok" else None
    return dict(hyper) if isinstance(hyper, dict) else None


def _rmse(y: npt.NDArray[np.float64], p: npt.NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean((y - p) ** 2))) if y.size else float("nan")


def _metrics(pipe: Any, ds: Any) -> dict[str, Any]:
    """RMSE per course (and per test track) on the split each course belongs to."""
    y = ds.y.reshape(ds.y.shape[0], -1)
    pred = np.asarray(pipe.predict(ds.X), dtype=np.float64).reshape(y.shape)
    per_course: dict[str, Any] = {}
    for course in sorted(set(ds.course.tolist())):
        m = ds.course == course
        entry: dict[str, Any] = {
            "split": str(ds.split[m][0]),
            "n": int(m.sum()),
            "rmse": _rmse(y[m], pred[m]),
        }
        if ds.help[m].any():
            entry["rmse_help"] = _rmse(y[m & ds.help], pred[m & ds.help])
        tracks = sorted({t for t in ds.track[m].tolist() if t})
        if tracks:
            entry["rmse_by_track"] = {
                t: _rmse(y[m & (ds.track == t)], pred[m & (ds.track == t)]) for t in tracks
            }
        per_course[course] = entry
    test = ds.test_mask
    return {
        "per_course": per_course,
        "train_rmse": _rmse(y[~test], pred[~test]),
        "test_rmse": _rmse(y[test], pred[test]) if test.any() else None,
    }


def policy_meta(
    *,
    name: str,
    version: str,
    protocol: Any,
    spec: FeatureSpec,
    scanners: list[dict[str, Any]],
    limits: dict[str, list[float]],
    reducer: dict[str, Any],
    model: dict[str, Any],
    dataset: dict[str, Any],
    split: dict[str, Any],
    metrics: dict[str, Any],
    alignment: dict[str, Any] | None = None,
    max_std_share: float | None = None,
    source_time: str | None = None,
    cwd: Path | None = None,
) -> dict[str, Any]:
    """Every manifest field but the pipeline and files (see DESIGN.md's artifact contract).

    ``max_std_share``: the chair's uncertainty fallback (``uncertainty`` in the manifest; ``None`` never falls
    back, and a model without a std never does either).

    ``model`` without ``cell`` / ``chosen_by`` (a policy fitted by hand) gets the cell's name and
    ``chosen_by: "given"``.
    """
    here = cwd or Path.cwd()
    from ladpipe.learn.cell import cell_name

    model = {"cell": cell_name(str(reducer["name"]), str(model["name"])), "chosen_by": "given", **model}
    return {
        "name": name,
        "version": version,
        "created": created_utc(source_time, here),
        "git": git_info(here),
        "protocol": {
            "name": protocol.name,
            "version": protocol.version,
            "rate_hz": protocol.rate_hz,
            "clock": protocol.clock,
            "topics": dict(protocol.topics),
        },
        "features": {
            "spec": spec.to_dict(),
            "n_features": len(spec.names),
            "transform": "ladpipe.runtime.features: merge_scans -> invert -> feature_vector",
            "scanners": scanners if spec.scan else [],
        },
        "target": {"names": list(protocol.target), "bypass": dict(protocol.bypass)},
        # how the chair samples its inputs (ladpipe.runtime.sampling), the one statement of every input rule:
        # latest at or before the tick, each max age, the gaze rule, and no delay (the policy acts on the
        # current inputs)
        "sampling": compile_plan(protocol).to_dict(),
        "alignment": alignment or {"chair_delay_ms": 0.0},
        "limits": limits,
        "uncertainty": {"max_std_share": max_std_share},
        "reducer": reducer,
        "model": model,
        "dataset": dataset,
        "split": split,
        "metrics": metrics,
        "libraries": library_versions(),
    }


def _alignment(info: dict[str, Any] | None) -> dict[str, Any]:
    """What the manifest says about timing: the delay training paired features with, and the chair's."""
    info = info or {}
    return {
        "training": {
            "mode": info.get("mode"),
            "delay_ms": {k: v.get("delay_ms") for k, v in (info.get("demonstrators") or {}).items()}
            or info.get("delay_ms"),
            "rule": info.get("rule"),
        },
        "chair_delay_ms": 0.0,
        "chair": "the policy acts on the current inputs: trained to give at t the help the demonstrator gave "
        "d later, it anticipates rather than waits",
    }


def train_and_export(
    dataset_dir: str | Path,
    out: str | Path,
    *,
    params_path: str | Path = "params.yaml",
    sweep_dir: str | Path = "reports/sweep",
    reducer: str | None = None,
    model: str | None = None,
    protocol: str | Path | None = None,
) -> Path:
    """Refit the chosen cell on all training rows and write the artifact to ``out``; returns ``out``.

    The cell is the sweep's choice on training data (or ``reducer`` and ``model`` when given); ``protocol``
    names the dataset's protocol file where it is not one of ``pipelines/`` (default: the one ``info.json``
    names)::

        from ladpipe.artifacts import train_and_export
        artifact = train_and_export("data/dataset", "models/assist-policy", sweep_dir="reports/sweep")
        print(sorted(p.name for p in artifact.iterdir()))
    """
    dataset_dir, out, params_path, sweep_dir = Path(dataset_dir), Path(out), Path(params_path), Path(sweep_dir)
    from ladpipe.dataset import load_dataset
    from ladpipe.dataset.load import dataset_protocol
    from ladpipe.learn import MODELS, REDUCERS, fit_cell
    from ladpipe.learn.cell import cell_name

    inputs = [dataset_dir, params_path, sweep_dir]
    claim(out, inputs=inputs)  # before the fit: a refused folder costs no time
    params = load_params(params_path)
    pp = params.policy
    red_name, model_name, chosen_by = _pick_cell(reducer, model, pp, sweep_dir)
    unknown = [n for n, table in ((red_name, REDUCERS), (model_name, MODELS)) if n not in table]
    if unknown:
        raise UsageError(
            f"unknown reducer/model {unknown}",
            path=params_path,
            fix=f"reducers: {', '.join(REDUCERS)}; models: {', '.join(MODELS)}",
        )
    ds = load_dataset(dataset_dir)
    built_with = dataset_protocol(dataset_dir, ds.info, protocol)
    hyper = pp.hyper if pp.hyper is not None else _sweep_hyper(sweep_dir, red_name, model_name)
    pipe, info = fit_cell(ds, red_name, model_name, sweep_params(params), hyper=hyper)
    spec = FeatureSpec.from_dict(ds.info["feature_spec"])
    train_y = ds.y[ds.train_mask].reshape(int(ds.train_mask.sum()), -1)
    limits = pp.limits or {
        t: [float(train_y[:, i].min()), float(train_y[:, i].max())] for i, t in enumerate(ds.target_names)
    }
    scanners = ds.info.get("scanners")
    if not scanners:
        raise DataError(
            "the dataset records no scanner geometry, so the chair could not merge its scans as training did",
            path=Path(dataset_dir) / "info.json",
            fix="rebuild it with `ladpipe sync` and `ladpipe dataset` (sync records each scanner's layout and mount)",
        )
    red_est = pipe.named_steps["reduce"]
    model_est = pipe.named_steps["model"]
    meta = policy_meta(
        name=pp.name,
        version=pp.version,
        protocol=built_with,
        spec=spec,
        scanners=jsonable(scanners),
        limits={k: [float(v[0]), float(v[1])] for k, v in limits.items()},
        reducer={
            "name": red_name,
            "class": type(red_est).__name__,
            "params": jsonable(red_est.get_params()),
        },
        model={
            "name": model_name,
            "class": type(model_est).__name__,
            "params": jsonable(model_est.get_params()),
            "hyper": jsonable(info.get("hyper", {})),
            "cell": cell_name(red_name, model_name),
            "chosen_by": chosen_by,
            "fitted": jsonable(info.get("fitted", {})),
        },
        dataset={
            "hash": ds.info.get("dataset_hash"),
            "n_train": int(ds.train_mask.sum()),
            "n_test": int(ds.test_mask.sum()),
            "path": str(dataset_dir),
            "scanners_source": "dataset",
        },
        alignment=_alignment(ds.info.get("alignment")),
        max_std_share=pp.max_std_share,
        split=jsonable(ds.info.get("split", {})),
        metrics=jsonable(_metrics(pipe, ds)),
        source_time=ds.info.get("created"),
    )
    rng = np.random.default_rng(0)
    rows = np.sort(rng.choice(ds.X.shape[0], size=min(256, ds.X.shape[0]), replace=False))
    return export_policy(pipe, out, meta=meta, probe=ds.X[rows], inputs=inputs)
