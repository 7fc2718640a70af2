"""Data quality: the dataset stage's per-session summary (samples, drops and why, shares) and its totals
(``quality.json``)."""

from __future__ import annotations

from ladpipe.report.document import Document, Heading, Paragraph, Table
from ladpipe.report.formatting import fmt
from ladpipe.report.inputs import ReportInputs, read_output

__all__ = ["quality_section"]


def quality_section(doc: Document, inputs: ReportInputs) -> None:
    """The dataset's ``quality.json`` as a table per session and a line of totals."""
    q = read_output(inputs.dataset / "quality.json")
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
            [[name, *[fmt(s.get(k), 3) for k in keys]] for name, s in sessions.items()],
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
                "Totals: " + ", ".join(f"{k} = {fmt(v, 3)}" for k, v in flat.items() if not isinstance(v, dict | list))
            )
        )

