"""The generalisation report: Table I, Figures 3 and 6, Table II, data quality and provenance."""

from ladpipe.report.build import ReportInputs, build_report, grid_table, table2_table
from ladpipe.report.document import Document, render_html, render_markdown

__all__ = [
    "Document",
    "ReportInputs",
    "build_report",
    "grid_table",
    "render_html",
    "render_markdown",
    "table2_table",
]
