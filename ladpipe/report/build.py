"""The generalisation report: does the learned help generalise to an unseen course, and which cell makes it so.

``build_report`` reads what the stages wrote (paths from ``params.yaml``'s ``report`` section, defaults below),
assembles a :class:`~ladpipe.report.document.Document` of tables and figures, and writes ``report.md``,
``report.html`` (self-contained), ``report.json`` (DVC metrics) and ``plots/*.csv`` (DVC plots) into ``out``,
atomically as one folder. A missing input removes its section with a line that says why, never the whole report.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe import __version__
from ladpipe.errors import DataError, LadpipeError
from ladpipe.io import atomic_dir, atomic_path, claim, safe_name
from ladpipe.report.document import Document, Heading, Image, Paragraph, Table, render_html, render_markdown
from ladpipe.report.figures import TrackTrace, plot_completion, plot_grid, plot_paths, plot_tracks
from ladpipe.report.timing import timing_section
from ladpipe.yamlfile import read_yaml

__all__ = ["ReportInputs", "build_report", "grid_table", "table2_table"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ReportInputs:
    """Where the stage outputs lie (all relative to the working directory unless absolute)."""

    sessions: Path = Path("data/raw/sessions.yaml")
    ingested: Path = Path("data/ingested")
    synced: Path = Path("data/synced")
    dataset: Path = Path("data/dataset")
    sweep: Path = Path("reports/sweep")
    artifact: Path = Path("models/assist-policy")
    closed_loop: Path = Path("data/closed_loop/sessions.yaml")
    params: Path = Path("params.yaml")

    @classmethod
    def from_params(cls, params_path: Path) -> ReportInputs:
        doc = _read_yaml(params_path) if params_path.exists() else {}
        section = doc.get("report") or {}
        return cls(**{k: Path(v) for k, v in section.items() if k in cls.__dataclass_fields__}, params=params_path)


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        doc = read_yaml(path, DataError, fix="check the file")
    except FileNotFoundError as err:
        raise DataError("not found", path=path, fix="check the file") from err
    return doc if isinstance(doc, dict) else {}


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as err:
        raise DataError(f"not valid JSON: {err}", path=path, fix="rerun the stage that writes it") from err


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def _pct(value: Any) -> str:
    return "–" if value is None or not np.isfinite(float(value)) else f"{100 * float(value):+.1f} %"


# ---------------------------------------------------------------------------------------------------- Table I


def grid_table(rows: Sequence[Mapping[str, Any]], metric: str, best: str | None, baseline: str | None,
               floor: float | None = None) -> Table:
    """Reducer x model grid of ``metric`` with row and column means; ``best`` (the selected cell) in bold,
    baseline marked †; with a ``floor`` every value is followed by its ratio to it, e.g. ``0.1000 (2.0x)``."""
    reducers = list(dict.fromkeys(str(r["reducer"]) for r in rows))
    models = list(dict.fromkeys(str(r["model"]) for r in rows))
    value = {(str(r["reducer"]), str(r["model"])): r.get(metric) for r in rows}
    body: list[list[str]] = []
    for red in reducers:
        cells, vals = [red], []
        for mod in models:
            v = value.get((red, mod))
            name = f"{red}__{mod}"
            text = _against(v, floor)
            if v is not None:
                vals.append(float(v))
            if name == best:
                text = f"**{text}**"
            if name == baseline:
                text = f"{text} †"
            cells.append(text)
        cells.append(_against(float(np.mean(vals)) if vals else None, floor))
        body.append(cells)
    col_means = []
    for mod in models:
        vals = [float(v) for (r, m), v in value.items() if m == mod and v is not None]
        col_means.append(_against(float(np.mean(vals)) if vals else None, floor))
    body.append(["mean", *col_means, ""])
    return Table(header=["reducer \\ model", *models, "mean"], rows=body)


def _against(value: Any, floor: float | None) -> str:
    """An RMSE and, where a floor is known, its ratio to the floor: ``0.1000 (2.0x)``."""
    text = _fmt(value)
    if floor and isinstance(value, int | float) and np.isfinite(value):
        text += f" ({float(value) / floor:.1f}x)"
    return text


_FLOOR_LABELS = {
    "truth_rmse": "the simulator's true help function evaluated on the dataset's own rows (the achievable floor)",
    "noise_std": "the demonstrator's noise std (a perfect model's RMSE if nothing else limits it)",
}


def _floor_line(floor: Mapping[str, Any]) -> str:
    """Which floor the report's ratios use, and its value."""
    if not floor.get("test"):
        return ("No measured floor (real recordings have no true function): RMSEs are shown without a ratio; "
                "read them against the residuals and the delay curve.")
    kind = str(floor.get("kind"))
    line = (f"Every RMSE is also shown as a multiple of the floor (e.g. 2.0x). Floor on the test course: RMSE "
            f"{_fmt(floor['test'])}, {_FLOOR_LABELS.get(kind, kind)}")
    if floor.get("train"):
        line += f"; on the training courses {_fmt(floor['train'])} (the CV and leave-one-course-out ratios)"
    if kind != "noise_std" and floor.get("noise_std"):
        line += f"; the noise std alone is {_fmt(floor['noise_std'])}"
    return line + (f" (source: {floor['source']})." if floor.get("source") else ".")


def _caps_line(meta: Mapping[str, Any], models: Sequence[str], cap_cost: Mapping[str, Any]) -> str:
    """Each model's row caps (final fit, tuning folds, leave-one-course-out fits) and what the capped final fits
    cost in RMSE (``metrics.json`` ``cap_cost``: the model's best cell by CV refit on more rows)."""
    caps = meta.get("row_caps") or {}
    n_train = meta.get("n_train")

    def cap(value: Any) -> str:
        if value is None or (isinstance(n_train, int) and value >= n_train):
            return "all"
        return f"{value:,}"

    parts = []
    for name in models:
        c = caps.get(name) or {}
        if c:
            parts.append(f"{name} {cap(c.get('fit'))} / {cap(c.get('tune'))} / {cap(c.get('loco'))}")
    if not parts:
        return ""
    total = f" {n_train:,}" if isinstance(n_train, int) else ""
    text = ("Rows each model saw (final fit / each tuning fold / each leave-one-course-out fit, seeded random "
            f"subsets of the{total} training rows where capped; the scaler sees every row, an autoencoder at most "
            "3,000): " + "; ".join(parts) + ".")
    costs = []
    for name in models:
        c = cap_cost.get(name)
        if not isinstance(c, Mapping) or not isinstance(c.get("test_rmse_more"), int | float):
            continue
        more = "all" if c.get("rows_more") == c.get("n_train") else f"{c.get('rows_more'):,}"
        shipped = f"at {c.get('rows_capped'):,} rows"
        if c.get("sparse"):
            shipped = (f"conditioned on {c.get('rows_conditioned'):,} rows through its {c.get('rows_capped'):,} as "
                       "inducing points")
        costs.append(f"{name} ({c.get('cell')}) {_fmt(c.get('test_rmse_capped'))} {shipped}, "
                     f"{_fmt(c.get('test_rmse_more'))} on {more} rows")
    if costs:
        text += (" What the caps cost (each capped model's best cell by CV as fitted, against a refit on more rows "
                 "with the same hyper-parameters, test RMSE; a GP keeps its kernel and conditions exactly on the "
                 "larger set): "
                 + "; ".join(costs) + ". A cap is lifted per model in params.yaml, sweep.fit_max_train "
                 "(only that model's cells rerun).")
    return text


def _given_line(meta: Mapping[str, Any], models: Sequence[str]) -> str:
    """What each model was given per cell (``table.json`` meta ``given``, from ``ladpipe.learn.sweep``)."""
    given = meta.get("given") or {}
    parts = [f"{name}: {given[name]}" for name in models if isinstance(given.get(name), str)]
    return ("What each model was given per cell. " + ". ".join(parts) + ". ") if parts else ""


def _summary_line(label: str, cell: Mapping[str, Any], floor: float | None) -> str:
    ci = cell.get("test_rmse_ci") or [None, None]
    return (f"{label} **{cell.get('cell')}**: CV RMSE {_fmt(cell.get('cv_rmse'))}, test RMSE "
            f"{_against(cell.get('test_rmse'), floor)} (95 % CI {_fmt(ci[0])}–{_fmt(ci[1])})")


def _noscan_line(rows: Sequence[Mapping[str, Any]], floor: float | None) -> str:
    """NoScan's best cell against the best cell with a scan, both by CV RMSE, with their test intervals."""
    def pick(keep: Any) -> Mapping[str, Any] | None:
        cands = [r for r in rows if keep(r) and r.get("cv_rmse") is not None]
        return min(cands, key=lambda r: float(r["cv_rmse"])) if cands else None

    no, scan = pick(lambda r: r["reducer"] == "NoScan"), pick(lambda r: r["reducer"] != "NoScan")
    if no is None or scan is None:
        return ""

    def text(r: Mapping[str, Any]) -> str:
        return (f"{r['cell']} {_against(r.get('test_rmse'), floor)} "
                f"[{_fmt(r.get('test_rmse_ci_low'))}–{_fmt(r.get('test_rmse_ci_high'))}]")

    return (f"Does the scan help? Without it (best NoScan cell by CV): {text(no)}; with it (best scan cell by CV): "
            f"{text(scan)} (test RMSE, 95 % CI).")


def _sweep_section(
    doc: Document, inputs: ReportInputs, summary: dict[str, Any], out: Path
) -> dict[str, Any] | None:
    table = _read_json(inputs.sweep / "table.json")
    if not table:
        doc.add(
            Heading("Generalisation (Table I)"),
            Paragraph(f"No sweep results at {inputs.sweep}: run `ladpipe sweep`."),
        )
        return None
    rows = [r for r in table["rows"] if r.get("status") == "ok"]
    failed = [r for r in table["rows"] if r.get("status") != "ok"]
    meta = table["meta"]
    metrics = meta.get("metrics") or {}
    selected = metrics.get("selected") or {}
    hindsight = metrics.get("hindsight_best") or {}
    baseline = metrics.get("baseline") or {}
    floor = meta.get("floor") or {}
    f_test, f_train = floor.get("test"), floor.get("train")
    summary.update(
        {
            "selected_cell": selected.get("cell"),
            "selected_cv_rmse": selected.get("cv_rmse"),
            "selected_test_rmse": selected.get("test_rmse"),
            "selected_over_floor": selected.get("test_over_floor"),
            "selected_vs_baseline": metrics.get("selected_vs_baseline"),
            "chosen_by": metrics.get("chosen_by"),
            "baseline_cell": baseline.get("cell"),
            "baseline_test_rmse": baseline.get("test_rmse"),
            "hindsight_best_cell": hindsight.get("cell"),
            "hindsight_best_test_rmse": hindsight.get("test_rmse"),
            "floor_rmse": f_test,
            "floor_kind": floor.get("kind"),
            "cells_ok": len(rows),
            "cells_failed": len(failed),
            "failed_cells": [r["cell"] for r in failed],
        }
    )
    info = _read_json(inputs.dataset / "info.json") or {}
    by_lap = (info.get("split") or {}).get("key") == "lap"
    where = "the test laps" if by_lap else "the unseen course"
    units = (
        sorted(
            {str(f.get("units") or f.get("unit") or "") for f in info.get("target", []) if isinstance(f, dict)} - {""}
        )
        if isinstance(info.get("target"), list)
        else []
    )
    unit = ", ".join(units) or ("m/s and rad/s" if by_lap else "rad/s")
    doc.add(Heading(f"Generalisation to {where} (Table I)"))
    lines = [
        f"{len(rows)} cells scored on {where}"
        + (f"; {len(failed)} failed: {', '.join(r['cell'] for r in failed)} (errors below)" if failed else "")
        + "."
    ]
    if selected:
        lines.append(
            _summary_line("Shipped cell", selected, f_test)
            + f", chosen by the {metrics.get('chosen_by')}. Against the baseline {baseline.get('cell')} "
            f"(test RMSE {_against(baseline.get('test_rmse'), f_test)}): relative improvement "
            f"{_pct(metrics.get('selected_vs_baseline'))}."
        )
    if hindsight:
        lines.append(
            _summary_line("In hindsight, the lowest test RMSE was", hindsight, f_test)
            + ": picked by the test course itself, so it is shown for reference and never shipped."
        )
    lines.append(_floor_line(floor))
    full = [r for r in rows if r["reducer"] == "FullScan" and r.get("test_rmse") is not None]
    reduced = [r for r in rows if r["reducer"] not in ("FullScan",) and r.get("rel_fullscan") is not None]
    if full and reduced:
        wins = sum(1 for r in reduced if float(r["rel_fullscan"]) > 0)
        lines.append(f"Reduced scans beat FullScan with the same model in {wins} of {len(reduced)} cells.")
    noscan = _noscan_line(rows, f_test)
    if noscan:
        lines.append(noscan)
    doc.add(Paragraph(" ".join(lines)))
    models_run = list(dict.fromkeys(str(r["model"]) for r in table["rows"]))
    capped = metrics.get("cells_time_capped")
    reproducible = (
        "no cell reached a time cap, so every result is reproducible"
        if capped == 0
        else f"{capped} cell(s) reached a time cap (column time_capped): their results depend on timing"
        if capped
        else "see the column time_capped for cells whose results depend on timing"
    )
    doc.add(
        Paragraph(
            "Budgets: every model had the same tuning budget per cell: a number of trials, each tuning fit bounded "
            "by a count of work (libsvm iterations, forest trees; GPs by marginal-likelihood evaluations), with "
            "CPU-second caps per trial and per cell as safety nets (`reports/sweep/table.csv` columns trials_given "
            f"/ tune_seconds_given and what each used); {reproducible}. "
            + _given_line(meta, models_run)
            + _caps_line(meta, models_run, metrics.get("cap_cost") or {})
        )
    )
    chosen = selected.get("cell")
    g = grid_table(rows, "test_rmse", chosen, baseline.get("cell"), f_test)
    pooled = "; several targets pooled" if len(info.get("target_names") or []) > 1 else ""
    doc.add(
        Table(
            g.header, g.rows, caption=f"Test RMSE on {where} ({unit}{pooled}; x: multiple of the floor). Bold: the "
            "shipped cell (chosen on the training courses); †: baseline."
        )
    )
    if rows:
        heat = plot_grid(rows, out / "table1.png", best=chosen, baseline=baseline.get("cell"), unit=unit)
        doc.add(Image(heat, f"Table I as a heat map: test RMSE ({unit}) with its 95 % block-bootstrap interval; "
                            "boxed: the shipped cell (chosen on the training courses); †: baseline."))
    for metric, caption in (
        ("cv_rmse", "Cross-validation RMSE on the training courses (the selection's score)"),
        ("loco_rmse", "Leave-one-course-out RMSE (mean over held-out training courses)"),
    ):
        if any(r.get(metric) is not None for r in rows):
            g = grid_table(rows, metric, chosen, None, f_train)
            doc.add(Table(g.header, g.rows, caption=caption))
    top = sorted(rows, key=lambda r: float(r["cv_rmse"]) if r.get("cv_rmse") is not None else float("inf"))[:15]
    tracks = sorted(k for k in (rows[0] if rows else {}) if k.startswith("test_rmse_track"))
    doc.add(
        Table(
            header=[
                "cell",
                "CV RMSE",
                "test RMSE",
                "95 % CI",
                *[t.removeprefix("test_rmse_") for t in tracks],
                "vs baseline",
                "vs FullScan",
                "trials used/given",
                "tuning s used/given",
            ],
            rows=[
                [
                    f"**{r['cell']}**" if r["cell"] == chosen else r["cell"],
                    _fmt(r.get("cv_rmse")),
                    _against(r["test_rmse"], f_test),
                    f"{_fmt(r.get('test_rmse_ci_low'))}–{_fmt(r.get('test_rmse_ci_high'))}",
                    *[_fmt(r.get(t)) for t in tracks],
                    _pct(r.get("rel_baseline")),
                    _pct(r.get("rel_fullscan")),
                    f"{_fmt(r.get('trials_run'))}/{_fmt(r.get('trials_given'))}",
                    f"{_fmt(r.get('tune_seconds_used'), 0)}/{_fmt(r.get('tune_seconds_given'), 0)}",
                ]
                for r in top
            ],
            caption=f"The {len(top)} cells with the lowest CV RMSE (the selection's order; bold: shipped), with "
            "test block-bootstrap confidence intervals and relative improvements.",
        )
    )
    if failed:
        doc.add(
            Table(
                ["cell", "error"],
                [[r["cell"], str(r.get("error", ""))[:200]] for r in failed],
                caption="Cells that failed",
            )
        )
    return {"rows": rows, "selected": chosen, "baseline": baseline.get("cell")}


# ---------------------------------------------------------------------------------------------------- Figures


def _test_predictions(inputs: ReportInputs, cell: str) -> FloatArray | None:
    path = inputs.sweep / "cells" / f"{cell}.pred.npz"
    if not path.exists():
        return None
    with np.load(path, allow_pickle=False) as z:
        return np.asarray(z["pred"], dtype=np.float64)


def _figure_sections(
    doc: Document,
    inputs: ReportInputs,
    out: Path,
    sweep: dict[str, Any] | None,
    plots: dict[str, list[dict[str, Any]]],
) -> None:
    from ladpipe.dataset import load_dataset

    if not (inputs.dataset / "info.json").exists():
        doc.add(Heading("Predictions over time (Figure 3)"), Paragraph(f"No dataset at {inputs.dataset}."))
        return
    data = load_dataset(inputs.dataset)
    test = data.subset(data.test_mask)
    y = test.y.reshape(test.y.shape[0], -1)
    preds: dict[str, FloatArray] = {}  # "selected: cell" -> (n_test, n_targets)
    if sweep:
        for label, cell in (("selected", sweep["selected"]), ("baseline", sweep["baseline"])):
            p = _test_predictions(inputs, cell) if cell else None
            if p is not None and p.shape[0] == y.shape[0]:
                preds[f"{label}: {cell}"] = p.reshape(y.shape)
    by_lap = (data.info.get("split") or {}).get("key") == "lap" and bool((test.lap >= 0).all())
    if by_lap:
        _laps_section(doc, out=out, test=test, y=y, names=data.target_names, preds=preds, plots=plots)
    else:
        _tracks_section(doc, out=out, test=test, y=y[:, 0], preds={k: v[:, 0] for k, v in preds.items()}, plots=plots)
    if not preds:
        doc.add(Paragraph("Predictions of the selected and baseline cells were not found in the sweep folder."))
    _paths_section(doc, inputs, out, data, {k: v[:, 0] for k, v in preds.items()})


def _tracks_section(
    doc: Document,
    *,
    out: Path,
    test: Any,
    y: FloatArray,
    preds: dict[str, FloatArray],
    plots: dict[str, list[dict[str, Any]]],
) -> None:
    """Figure 3's view: one panel per test track (the session with the demonstrator present on it)."""
    doc.add(Heading("Predicted against demonstrated assistance (Figure 3)"))
    traces = []
    for track in sorted(set(test.track.tolist())):
        m = test.track == track
        m &= test.session == sorted(set(test.session[m].tolist()))[0]
        order = np.argsort(test.t_ns[m], kind="stable")
        t = (test.t_ns[m][order] - test.t_ns[m].min()) / 1e9
        trace = TrackTrace(track or "?", t, y[m][order], {k: v[m][order] for k, v in preds.items()})
        traces.append(trace)
        plots[f"track_{safe_name(track or 'x', what='track')}"] = _plot_rows(trace)
    if traces:
        img = plot_tracks(traces, out / "fig3_tracks.png")
        doc.add(Image(img, "Demonstrated (black) and predicted assistance on each test track of the unseen course."))


def _plot_rows(trace: TrackTrace) -> list[dict[str, Any]]:
    """A trace as DVC plot rows (``t_s``, ``demonstrated``, one column per predictor)."""
    return [
        {
            "t_s": round(float(ti), 3),
            "demonstrated": float(d),
            **{k.split(":")[0]: float(v[i]) for k, v in trace.predicted.items()},
        }
        for i, (ti, d) in enumerate(zip(trace.t_s, trace.demonstrated, strict=True))
    ]


def normalised_rmse(y: FloatArray, pred: FloatArray) -> float:
    """RMSE divided by the range of the demonstrated signal (0 where the demonstration is constant)."""
    span = float(np.max(y) - np.min(y)) if y.size else 0.0
    return float(np.sqrt(np.mean((pred - y) ** 2)) / span) if span > 0 else float("nan")


def _laps_section(
    doc: Document,
    *,
    out: Path,
    test: Any,
    y: FloatArray,
    names: Sequence[str],
    preds: dict[str, FloatArray],
    plots: dict[str, list[dict[str, Any]]],
) -> None:
    """The one-shot protocol's views: normalised RMSE per test lap for every output (the 2016 paper's Fig. 5)
    and estimated against demonstrated assistance over representative laps (its Fig. 4)."""
    laps = sorted(set(test.lap.tolist()))
    doc.add(Heading("Normalised RMSE per test lap (one-shot protocol, Figure 5)"))
    rows = []
    for lap in laps:
        m = test.lap == lap
        cells = [str(lap)]
        for p in preds.values():
            cells += [_fmt(normalised_rmse(y[m, j], p[m, j]), 3) for j in range(y.shape[1])]
        rows.append(cells)
    header = ["lap", *[f"{label.split(':')[0]} {n}" for label in preds for n in names]]
    doc.add(
        Table(
            header,
            rows,
            caption="RMSE / range of the demonstrated signal in that lap, per output; "
            "trained on one demonstration lap.",
        )
    )
    doc.add(Heading("Estimated against demonstrated assistance (Figure 4)"))
    pick = sorted({laps[0], laps[len(laps) // 2], laps[-1]})
    for j, name in enumerate(names):
        traces = []
        for lap in pick:
            m = test.lap == lap
            order = np.argsort(test.t_ns[m], kind="stable")
            t = (test.t_ns[m][order] - test.t_ns[m].min()) / 1e9
            trace = TrackTrace(f"lap {lap}: {name}", t, y[m, j][order], {k: v[m, j][order] for k, v in preds.items()})
            traces.append(trace)
            plots[f"lap_{lap}_{name}"] = _plot_rows(trace)
        img = plot_tracks(traces, out / f"fig4_{name}.png", ylabel=name)
        doc.add(Image(img, f"{name}: demonstrated (black) and estimated on laps {', '.join(map(str, pick))}."))


def _paths_section(doc: Document, inputs: ReportInputs, out: Path, data: Any, preds: dict[str, FloatArray]) -> None:
    import polars as pl

    try:
        from ladpipe.sim import load_course
    except ImportError:
        return
    doc.add(Heading("Where assistance happens (Figure 6)"))
    for course in sorted(set(data.course.tolist())):
        m = data.course == course
        sessions = sorted(set(data.session[m].tolist()))
        frames = []
        for s in sessions:
            path = inputs.synced / f"{s}.parquet"
            if path.exists():
                frames.append(pl.read_parquet(path, columns=["t_ns", "x", "y"]).with_columns(session=pl.lit(s)))
        if not frames:
            continue
        poses = pl.concat(frames)
        keys = pl.DataFrame(
            {
                "session": data.session[m],
                "t_ns": data.t_ns[m],
                "demo": (data.y[m] if data.y.ndim == 1 else data.y[m][:, 0]),
            }
        )
        joined = keys.join(poses, on=["session", "t_ns"], how="left")
        predicted = None
        shipped = next((v for k, v in preds.items() if k.startswith("selected")), None)
        if shipped is not None and data.split[m][0] == "test":
            predicted = shipped[np.isin(np.flatnonzero(data.test_mask), np.flatnonzero(m))]
        try:
            geometry = load_course(course)
        except LadpipeError:  # a real course has no simulator map: draw the paths alone
            polygons: list[FloatArray] = []
        else:
            polygons = [np.asarray(p) for p in geometry.polygons]
        xs = joined["x"].to_numpy()
        ys = joined["y"].to_numpy()
        paths = [
            (
                poses.filter(pl.col("session") == s)["x"].to_numpy(),
                poses.filter(pl.col("session") == s)["y"].to_numpy(),
            )
            for s in sessions
        ]
        img = plot_paths(
            polygons=polygons,
            paths=paths,
            points=(xs, ys),
            demonstrated=joined["demo"].to_numpy(),
            predicted=predicted,
            path=out / f"fig6_course_{safe_name(str(course), what='course', path=inputs.dataset)}.png",
            title=f"course {course}",
        )
        doc.add(
            Image(
                img,
                f"Course {course}: driven paths, coloured by demonstrated"
                + (" and predicted (shipped cell)" if predicted is not None else "")
                + " |assistance|.",
            )
        )


# ---------------------------------------------------------------------------------------------------- Table II


_CONDITIONS = {"nohelp": "no help", "human": "human help", "policy": "machine help"}
#: The report.json key of each help condition's improvement (``completion_improvement_<key>_<track>``).
_METRIC_KEYS = {"human": "demonstrator", "policy": "policy"}
#: Figures that count events per trial.
_COUNTS = ("help_requests", "safety_stops", "collisions", "fallbacks")


def _spread(row: Mapping[str, Any], name: str, digits: int = 2) -> str:
    """``mean ± std`` of a figure over a row's trials; a count that is the same in every trial as a whole
    number."""
    mean, std = row.get(f"{name}_mean"), row.get(f"{name}_std")
    if mean is None:
        return "–"
    if name in _COUNTS and not std and float(mean).is_integer():
        return str(int(mean))
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if std and row.get("n", 0) > 1 else "")


def _improvement(row: Mapping[str, Any]) -> str:
    if row.get("improvement") is None:
        return "–"
    return f"{_pct(row['improvement'])} [{_pct(row['improvement_low'])}, {_pct(row['improvement_high'])}]"


def table2_table(rows: Sequence[Mapping[str, Any]]) -> Table:
    """Table II from :func:`ladpipe.trials.trials_table` rows: per track and condition, the trials' completion
    time, the improvement over no help, path, clearance, help requests, safety events, fallbacks and jerk."""
    header = ["track", "condition", "trials", "completion (s)", "improvement [95 % CI]", "path (m)",
              "min clearance (m)", "mean clearance (m)", "help requests", "safety stops", "collisions",
              "fallbacks", "angular jerk (rad/s³)"]
    body = []
    days = len({r.get("day") for r in rows}) > 1
    for r in rows:
        completion = _spread(r, "completion_s", 1)
        fb = _spread(r, "fallbacks", 1)
        if r.get("help_ticks") is not None and fb != "–":
            fb = f"{fb} (of {r['help_ticks']} help ticks)"
        body.append(
            [
                f"{r['track']} (day {r['day']})" if days else str(r["track"]),
                _CONDITIONS.get(str(r["condition"]), str(r["condition"])),
                f"{r['finished']} of {r['n']}" if r["finished"] != r["n"] else str(r["n"]),
                completion,
                _improvement(r),
                _spread(r, "path_m", 1),
                _spread(r, "clearance_min_m"),
                _spread(r, "clearance_mean_m"),
                _spread(r, "help_requests", 1),
                _spread(r, "safety_stops", 1),
                _spread(r, "collisions", 1),
                fb,
                _spread(r, "jerk_rms"),
            ]
        )
    jerk = next((r.get("jerk_topic") for r in rows if r.get("jerk_topic")), None)
    return Table(
        header,
        body,
        caption="Per track and condition, over the recorded trials (mean ± sample std; trials: finished of "
        "run where not all finished): completion time; improvement = 1 - mean / mean without help on the same "
        "track and day, with its seeded 95 % bootstrap interval; odometry path length; the merged scan's nearest "
        "return (minimum and mean over the grid's ticks); rising edges of help, safety-stop and collision topics (– "
        "where not recorded); the policy's fallbacks while help was held; the RMS angular jerk of "
        + (f"{jerk} (the executed command)." if jerk else "the command."),
    )


def _table2_section(doc: Document, inputs: ReportInputs, out: Path, summary: dict[str, Any]) -> None:
    from ladpipe.protocol import load_protocol
    from ladpipe.trials import cross_check, trials_table

    doc.add(Heading("Track completion times (Table II)"))
    source = inputs.closed_loop if inputs.closed_loop.exists() else inputs.sessions
    if not source.exists():
        doc.add(Paragraph(f"No sessions manifest at {inputs.sessions}."))
        return
    params = _read_yaml(inputs.params) if inputs.params.exists() else {}
    try:
        protocol = load_protocol(str(params.get("protocol") or "generalisation-2019"))
        table = trials_table([source], protocol)
    except LadpipeError as err:
        doc.add(Paragraph(f"No Table II: {err.line()}"))
        return
    rows = table.rows
    conditions = {str(r["condition"]) for r in rows}
    doc.add(
        Paragraph(
            f"From the logs of the {len(table.trials)} trials in {source} (each session's `condition`), measured "
            f"as protocol {protocol.name} says (its `trials` section: start {protocol.trials.start.kind}, finish "
            f"{protocol.trials.finish.kind})."
            + ("" if "policy" in conditions else " No machine-help trials (the closed-loop stage writes "
               f"{inputs.closed_loop}).")
        )
    )
    doc.add(table2_table(rows))
    check = cross_check(table, [source])
    if check is not None:
        doc.add(
            Paragraph(
                f"Cross-check: the log-derived completion times of {check['n']} simulated trials differ from the "
                f"simulator's own by at most {check['max_abs_diff_s']:.2f} s."
            )
        )
        summary["completion_vs_sim_max_abs_diff_s"] = check["max_abs_diff_s"]
    days = len({r["day"] for r in rows}) > 1
    for r in rows:
        key = _METRIC_KEYS.get(str(r["condition"]))
        if key is not None and r.get("improvement") is not None:
            name = f"completion_improvement_{key}_{r['track']}" + (f"_day{r['day']}" if days else "")
            summary[name] = r["improvement"]
            summary[f"{name}_low"], summary[f"{name}_high"] = r["improvement_low"], r["improvement_high"]
    groups = list(dict.fromkeys((str(r["track"]), int(r["day"])) for r in rows if r["track"] != "all"))
    bars = [
        (
            f"{track} (day {day})" if days else track,
            {
                _CONDITIONS.get(str(r["condition"]), str(r["condition"])): (
                    float(r["completion_s_mean"]), float(r.get("completion_s_std") or 0.0)
                )
                for r in rows
                if (r["track"], r["day"]) == (track, day) and r.get("completion_s_mean") is not None
            },
        )
        for track, day in groups
    ]
    img = plot_completion(bars, out / "table2.png")
    doc.add(Image(img, "Track completion times per condition (mean; error bars one sample standard deviation "
                       "over the repeated trials)."))


# ------------------------------------------------------------ quality, provenance


def _quality_section(doc: Document, inputs: ReportInputs) -> None:
    q = _read_json(inputs.dataset / "quality.json")
    doc.add(Heading("Data quality"))
    if not q:
        doc.add(Paragraph(f"No quality summary at {inputs.dataset}/quality.json."))
        return
    sessions = q.get("sessions") or {}
    keys: list[str] = []
    for s in sessions.values():
        for k, v in s.items():
            if isinstance(v, int | float | str | bool) and k not in keys:
                keys.append(k)
    doc.add(
        Table(
            ["session", *keys],
            [[name, *[_fmt(s.get(k), 3) for k in keys]] for name, s in sessions.items()],
            caption="Per session: samples, drops and why, shares (from the dataset stage).",
        )
    )
    totals = q.get("totals") or {}
    flat = {
        f"{k}.{sub}" if isinstance(v, dict) else k: (sv if isinstance(v, dict) else v)
        for k, v in totals.items()
        for sub, sv in (v.items() if isinstance(v, dict) else [(None, v)])
    }
    if flat:
        doc.add(
            Paragraph(
                "Totals: " + ", ".join(f"{k} = {_fmt(v, 3)}" for k, v in flat.items() if not isinstance(v, dict | list))
            )
        )


def _flat_params(params: Mapping[str, Any], prefix: str = "") -> list[list[str]]:
    """``params.yaml`` as (dotted key, value) rows, the way ``dvc exp run -S key=value`` names them."""
    rows = []
    for key, value in params.items():
        if isinstance(value, Mapping) and value:
            rows += _flat_params(value, f"{prefix}{key}.")
        else:
            rows.append([f"`{prefix}{key}`", json.dumps(value)])
    return rows


def _git_revision() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _provenance_section(doc: Document, inputs: ReportInputs, summary: dict[str, Any]) -> None:
    doc.add(Heading("Provenance"))
    rows = []
    if inputs.ingested.is_dir():
        for ij in sorted(inputs.ingested.glob("*/ingest.json")):
            info = _read_json(ij) or {}
            src = info.get("source") or {}
            rows.append(
                [
                    str(info.get("session", ij.parent.name)),
                    Path(str(src.get("path", "?"))).name,
                    str(src.get("format", "?")),
                    str(src.get("sha256", "?"))[:16],
                    "yes" if info.get("complete", True) else "**no**",
                ]
            )
    if rows:
        doc.add(Table(["session", "log", "format", "sha256 (first 16)", "complete"], rows, caption="Logs"))
    manifest = _read_json(inputs.artifact / "manifest.json") or {}
    dataset_hash = (_read_json(inputs.dataset / "info.json") or {}).get("dataset_hash")
    params = _read_yaml(inputs.params) if inputs.params.exists() else {}
    revision = _git_revision()
    facts = [
        ["protocol", str(params.get("protocol", "?"))],
        ["code revision", revision],
        ["ladpipe version", __version__],
        ["artifact", f"{manifest.get('name', '–')} {manifest.get('version', '')}".strip()],
        ["artifact content hash", str(manifest.get("content_hash", "–"))],
        ["dataset hash", str((manifest.get("dataset") or {}).get("hash") or dataset_hash or "–")],
    ]
    doc.add(Table(["what", "value"], facts))
    doc.add(Table(["parameter", "value"], _flat_params(params), caption="Parameters (params.yaml)"))
    summary.update({"code_revision": revision, "artifact_version": manifest.get("version")})


def build_report(
    out: str | Path,
    *,
    params_path: str | Path = Path("params.yaml"),
    inputs: ReportInputs | None = None,
    metrics_path: str | Path | None = None,
) -> Path:
    """Write the report folder ``out`` (report.md, report.html, figures, plots/) and its JSON metrics
    (``metrics_path``, default ``out/report.json``); returns the HTML page's path::

        from ladpipe.report import build_report
        page = build_report("reports/site", params_path="params.yaml")
        print("open", page)
    """
    out, params_path = Path(out), Path(params_path)
    metrics_path = None if metrics_path is None else Path(metrics_path)
    inputs = inputs or ReportInputs.from_params(params_path)
    read = [getattr(inputs, f) for f in ReportInputs.__dataclass_fields__]
    claim(out, inputs=read)  # refused before any work (atomic_dir checks again at the swap)
    summary: dict[str, Any] = {"ladpipe_version": __version__}
    plots: dict[str, list[dict[str, Any]]] = {}
    with atomic_dir(out, inputs=read) as tmp:
        doc = Document("ladpipe generalisation report")
        doc.add(
            Paragraph(
                "Learning Assistance by Demonstration: a model trained on some obstacle courses is scored "
                "on a course it has never seen (Schettino & Demiris 2019, Table I), and the help it gives "
                "is compared with human help (Table II)."
            )
        )
        sweep = _sweep_section(doc, inputs, summary, tmp)
        _figure_sections(doc, inputs, tmp, sweep, plots)
        _table2_section(doc, inputs, tmp, summary)
        _quality_section(doc, inputs)
        timing_section(doc, inputs, _read_json(inputs.dataset / "info.json") or {}, tmp)
        _provenance_section(doc, inputs, summary)
        (tmp / "report.md").write_text(render_markdown(doc, tmp), encoding="utf-8")
        (tmp / "report.html").write_text(render_html(doc), encoding="utf-8")
        (tmp / "plots").mkdir()
        for name, rows in plots.items():
            (tmp / "plots" / f"{name}.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
        if metrics_path is None:
            (tmp / "report.json").write_text(_metrics_json(summary), encoding="utf-8")
    if metrics_path is not None:
        with atomic_path(metrics_path) as tmp_metrics:
            tmp_metrics.write_text(_metrics_json(summary), encoding="utf-8")
    return out / "report.html"


def _metrics_json(summary: dict[str, Any]) -> str:
    return json.dumps({k: v for k, v in summary.items() if v is not None}, indent=2, sort_keys=True) + "\n"
