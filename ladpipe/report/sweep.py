"""Table I: the sweep's cells scored on the unseen course (or the test laps), the shipped cell against the baseline
and the floor, the budgets each model had and what its row caps cost (``reports/sweep/table.json``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.report.document import Document, Heading, Image, Paragraph, Table
from ladpipe.report.figures import plot_grid
from ladpipe.report.formatting import fmt, pct
from ladpipe.report.inputs import ReportInputs, read_output

__all__ = ["grid_table", "sweep_section"]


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
    text = fmt(value)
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
            f"{fmt(floor['test'])}, {_FLOOR_LABELS.get(kind, kind)}")
    if floor.get("train"):
        line += f"; on the training courses {fmt(floor['train'])} (the CV and leave-one-course-out ratios)"
    if kind != "noise_std" and floor.get("noise_std"):
        line += f"; the noise std alone is {fmt(floor['noise_std'])}"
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
            points = c.get("inducing", c.get("rows_capped"))
            through = f"its {points:,}" if points == c.get("rows_capped") else (
                f"{points:,} of its {c.get('rows_capped'):,}")
            shipped = f"conditioned on {c.get('rows_conditioned'):,} rows through {through} as inducing points"
        costs.append(f"{name} ({c.get('cell')}) {fmt(c.get('test_rmse_capped'))} {shipped}, "
                     f"{fmt(c.get('test_rmse_more'))} on {more} rows")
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
    return (f"{label} **{cell.get('cell')}**: CV RMSE {fmt(cell.get('cv_rmse'))}, test RMSE "
            f"{_against(cell.get('test_rmse'), floor)} (95 % CI {fmt(ci[0])}–{fmt(ci[1])})")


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
                f"[{fmt(r.get('test_rmse_ci_low'))}–{fmt(r.get('test_rmse_ci_high'))}]")

    return (f"Does the scan help? Without it (best NoScan cell by CV): {text(no)}; with it (best scan cell by CV): "
            f"{text(scan)} (test RMSE, 95 % CI).")


def sweep_section(
    doc: Document, inputs: ReportInputs, info: dict[str, Any], summary: dict[str, Any], out: Path
) -> dict[str, Any] | None:
    """Table I and its text from the sweep's ``table.json`` (``info`` is the dataset's ``info.json``: the split and
    the target's units); the headline figures go into ``summary``. Returns the cells scored, the shipped and the
    baseline cell, or None without a sweep."""
    table = read_output(inputs.sweep / "table.json")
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
    baseline = metrics.get("baseline") or {}
    floor = meta.get("floor") or {}
    f_test, f_train = floor.get("test"), floor.get("train")
    summary.update(_summary(rows, failed, metrics, floor))
    by_lap = (info.get("split") or {}).get("key") == "lap"
    where = "the test laps" if by_lap else "the unseen course"
    unit = _unit(info, by_lap)
    doc.add(Heading(f"Generalisation to {where} (Table I)"))
    doc.add(Paragraph(_headline(rows, failed, metrics, floor, where)))
    models_run = list(dict.fromkeys(str(r["model"]) for r in table["rows"]))
    doc.add(Paragraph(_budgets_line(meta, models_run)))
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
    doc.add(_top_table(rows, chosen, f_test))
    if failed:
        doc.add(
            Table(
                ["cell", "error"],
                [[r["cell"], str(r.get("error", ""))[:200]] for r in failed],
                caption="Cells that failed",
            )
        )
    return {"rows": rows, "selected": chosen, "baseline": baseline.get("cell")}


def _summary(
    rows: Sequence[Mapping[str, Any]],
    failed: Sequence[Mapping[str, Any]],
    metrics: Mapping[str, Any],
    floor: Mapping[str, Any],
) -> dict[str, Any]:
    """The sweep's headline figures as ``report.json`` keys: the shipped, baseline and hindsight cells, the floor
    and the cells that ran or failed."""
    selected = metrics.get("selected") or {}
    hindsight = metrics.get("hindsight_best") or {}
    baseline = metrics.get("baseline") or {}
    return {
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
        "floor_rmse": floor.get("test"),
        "floor_kind": floor.get("kind"),
        "cells_ok": len(rows),
        "cells_failed": len(failed),
        "failed_cells": [r["cell"] for r in failed],
    }


def _unit(info: Mapping[str, Any], by_lap: bool) -> str:
    """The target's units from ``info.json``; where it names none, the protocol's usual ones."""
    units = (
        sorted(
            {str(f.get("units") or f.get("unit") or "") for f in info.get("target", []) if isinstance(f, dict)} - {""}
        )
        if isinstance(info.get("target"), list)
        else []
    )
    return ", ".join(units) or ("m/s and rad/s" if by_lap else "rad/s")


def _headline(
    rows: Sequence[Mapping[str, Any]],
    failed: Sequence[Mapping[str, Any]],
    metrics: Mapping[str, Any],
    floor: Mapping[str, Any],
    where: str,
) -> str:
    """The paragraph under Table I's heading: cells scored and failed, the shipped cell against the baseline, the
    hindsight best, the floor, and whether reduced scans and the scan itself help."""
    selected = metrics.get("selected") or {}
    hindsight = metrics.get("hindsight_best") or {}
    baseline = metrics.get("baseline") or {}
    f_test = floor.get("test")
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
            f"{pct(metrics.get('selected_vs_baseline'))}."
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
    return " ".join(lines)


def _budgets_line(meta: Mapping[str, Any], models: Sequence[str]) -> str:
    """The budgets every model had, whether a time cap made any result depend on timing, what each model was
    given and its row caps."""
    metrics = meta.get("metrics") or {}
    capped = metrics.get("cells_time_capped")
    reproducible = (
        "no cell reached a time cap, so every result is reproducible"
        if capped == 0
        else f"{capped} cell(s) reached a time cap (column time_capped): their results depend on timing"
        if capped
        else "see the column time_capped for cells whose results depend on timing"
    )
    return (
        "Budgets: every model had the same tuning budget per cell: a number of trials, each tuning fit bounded "
        "by a count of work (libsvm iterations, forest trees; GPs by marginal-likelihood evaluations), with "
        "CPU-second caps per trial and per cell as safety nets (`reports/sweep/table.csv` columns trials_given "
        f"/ tune_seconds_given and what each used); {reproducible}. "
        + _given_line(meta, models)
        + _caps_line(meta, models, metrics.get("cap_cost") or {})
    )


def _top_table(rows: Sequence[Mapping[str, Any]], chosen: str | None, f_test: float | None) -> Table:
    """The cells with the lowest CV RMSE, in the selection's order, with their test figures and budgets used."""
    top = sorted(rows, key=lambda r: float(r["cv_rmse"]) if r.get("cv_rmse") is not None else float("inf"))[:15]
    tracks = sorted(k for k in (rows[0] if rows else {}) if k.startswith("test_rmse_track"))
    return Table(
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
                fmt(r.get("cv_rmse")),
                _against(r["test_rmse"], f_test),
                f"{fmt(r.get('test_rmse_ci_low'))}–{fmt(r.get('test_rmse_ci_high'))}",
                *[fmt(r.get(t)) for t in tracks],
                pct(r.get("rel_baseline")),
                pct(r.get("rel_fullscan")),
                f"{fmt(r.get('trials_run'))}/{fmt(r.get('trials_given'))}",
                f"{fmt(r.get('tune_seconds_used'), 0)}/{fmt(r.get('tune_seconds_given'), 0)}",
            ]
            for r in top
        ],
        caption=f"The {len(top)} cells with the lowest CV RMSE (the selection's order; bold: shipped), with "
        "test block-bootstrap confidence intervals and relative improvements.",
    )
