"""The generalisation report: does the learned help generalise to an unseen course, and which cell makes it so.

``build_report`` reads what the stages wrote (:class:`~ladpipe.report.inputs.ReportInputs`: paths from
``params.yaml``'s ``report`` section), assembles a :class:`~ladpipe.report.document.Document` from the sections in
reading order (Table I, the prediction figures, Table II, data quality, timing, provenance: one module each), and
writes ``report.md``, ``report.html`` (self-contained), ``report.json`` (DVC metrics) and ``plots/*.json`` (DVC
plots) into ``out``, atomically as one folder. A missing input removes its section with a line that says why,
never the whole report.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ladpipe import __version__
from ladpipe.io import atomic_dir, atomic_path, claim
from ladpipe.report.document import Document, Paragraph, render_html, render_markdown
from ladpipe.report.inputs import ReportInputs, read_output
from ladpipe.report.predictions import prediction_sections
from ladpipe.report.provenance import provenance_section
from ladpipe.report.quality import quality_section
from ladpipe.report.sweep import sweep_section
from ladpipe.report.table2 import table2_section
from ladpipe.report.timing import timing_section

__all__ = ["build_report"]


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
        info = read_output(inputs.dataset / "info.json") or {}
        sweep = sweep_section(doc, inputs, info, summary, tmp)
        prediction_sections(doc, inputs, tmp, sweep, plots)
        table2_section(doc, inputs, tmp, summary)
        quality_section(doc, inputs)
        timing_section(doc, inputs, info, tmp)
        provenance_section(doc, inputs, info, summary)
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
