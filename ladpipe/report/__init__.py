"""The generalisation report: Table I, Figures 3 and 6, Table II, data quality and provenance."""

from ladpipe.report.build import build_report
from ladpipe.report.document import Document, render_html, render_markdown
from ladpipe.report.inputs import ReportInputs
from ladpipe.report.sweep import grid_table
from ladpipe.report.table2 import table2_table

__all__ = [
    "Document",
    "ReportInputs",
    "build_report",
    "grid_table",
    "render_html",
    "render_markdown",
    "table2_table",
]
