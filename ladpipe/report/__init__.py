"""The generalisation report: Table I, Figures 3 and 6, Table II, data quality and provenance."""

from ladpipe.report.build import ReportInputs, build_report, completion_rows, grid_table
from ladpipe.report.document import Document, render_html, render_markdown

__all__ = [
    "Document",
    "ReportInputs",
    "build_report",
    "completion_rows",
    "grid_table",
    "render_html",
    "render_markdown",
]
