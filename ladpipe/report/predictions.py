"""Predicted against demonstrated assistance on the test data: per test track (Figure 3), or per test lap under
the one-shot protocol (its Figures 4 and 5), and where on each course assistance happens (Figure 6)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.arrays import F64
from ladpipe.errors import LadpipeError
from ladpipe.io import safe_name
from ladpipe.report.document import Document, Heading, Image, Paragraph, Table
from ladpipe.report.figures import TrackTrace, plot_paths, plot_tracks
from ladpipe.report.formatting import fmt
from ladpipe.report.inputs import ReportInputs, cell_predictions

__all__ = ["normalised_rmse", "prediction_sections"]


def prediction_sections(
    doc: Document,
    inputs: ReportInputs,
    out: Path,
    sweep: dict[str, Any] | None,
    plots: dict[str, list[dict[str, Any]]],
) -> None:
    """The figures of the dataset's test rows against the sweep's saved predictions of the shipped and baseline
    cells (``sweep``: what :func:`~ladpipe.report.sweep.sweep_section` returned); ``plots`` receives each trace as
    DVC plot rows."""
    from ladpipe.dataset import load_dataset

    if not (inputs.dataset / "info.json").exists():
        doc.add(Heading("Predictions over time (Figure 3)"), Paragraph(f"No dataset at {inputs.dataset}."))
        return
    data = load_dataset(inputs.dataset)
    test = data.subset(data.test_mask)
    y = test.y.reshape(test.y.shape[0], -1)
    preds: dict[str, F64] = {}  # "selected: cell" -> (n_test, n_targets)
    if sweep:
        for label, cell in (("selected", sweep["selected"]), ("baseline", sweep["baseline"])):
            p = cell_predictions(inputs, cell) if cell else None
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
    y: F64,
    preds: dict[str, F64],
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


def normalised_rmse(y: F64, pred: F64) -> float:
    """RMSE divided by the range of the demonstrated signal (0 where the demonstration is constant)."""
    span = float(np.max(y) - np.min(y)) if y.size else 0.0
    return float(np.sqrt(np.mean((pred - y) ** 2)) / span) if span > 0 else float("nan")


def _laps_section(
    doc: Document,
    *,
    out: Path,
    test: Any,
    y: F64,
    names: Sequence[str],
    preds: dict[str, F64],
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
            cells += [fmt(normalised_rmse(y[m, j], p[m, j]), 3) for j in range(y.shape[1])]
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


def _paths_section(doc: Document, inputs: ReportInputs, out: Path, data: Any, preds: dict[str, F64]) -> None:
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
            polygons: list[F64] = []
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


