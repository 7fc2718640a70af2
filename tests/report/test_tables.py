"""Exact tests of the report's tables and documents on hand-built inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ladpipe.report import Document, grid_table, render_html, render_markdown, table2_table
from ladpipe.report.document import Heading, Image, Paragraph, Table
from ladpipe.report.figures import plot_completion
from ladpipe.sessions import Session, write_sessions
from ladpipe.sim import table2

ROWS = [
    {"reducer": "FullScan", "model": "Ridge", "test_rmse": 0.30},
    {"reducer": "FullScan", "model": "GP-SE", "test_rmse": 0.20},
    {"reducer": "SubSamp16", "model": "Ridge", "test_rmse": 0.10},
    {"reducer": "SubSamp16", "model": "GP-SE", "test_rmse": None},
]


def test_grid_table_means_and_marks() -> None:
    t = grid_table(ROWS, "test_rmse", best="SubSamp16__Ridge", baseline="FullScan__GP-SE")
    assert t.header == ["reducer \\ model", "Ridge", "GP-SE", "mean"]
    assert t.rows[0] == ["FullScan", "0.3000", "0.2000 †", "0.2500"]
    assert t.rows[1] == ["SubSamp16", "**0.1000**", "–", "0.1000"]
    assert t.rows[2] == ["mean", "0.2000", "0.2000", ""]


def test_table2_from_simulated_sessions(tmp_path: Path) -> None:
    sessions = [
        Session(
            "nh",
            tmp_path / "a.mcap",
            "C",
            1,
            "P1",
            "none",
            "test",
            track="track1",
            extra={"sim": {"condition": "nohelp", "completion_s": 100.0, "safety_stops": 3}},
        ),
        Session(
            "d",
            tmp_path / "b.mcap",
            "C",
            1,
            "P1",
            "D1",
            "test",
            track="track1",
            extra={"sim": {"condition": "demonstrator", "completion_s": 80.0}},
        ),
        Session(
            "p1",
            tmp_path / "c.mcap",
            "C",
            2,
            "P1",
            "policy",
            "test",
            track="track1",
            extra={"sim": {"condition": "policy", "completion_s": 90.0, "fallbacks": 2, "policy_help_ticks": 40}},
        ),
        Session(
            "p2",
            tmp_path / "d.mcap",
            "C",
            2,
            "P1",
            "policy",
            "test",
            track="track1",
            extra={"sim": {"condition": "policy", "completion_s": 92.0}},
        ),
    ]
    write_sessions(tmp_path / "sessions.yaml", sessions)
    t = table2_table(table2(tmp_path / "sessions.yaml"))
    assert t.header[:4] == ["track", "no help", "human help", "machine help"]
    row = t.rows[0]
    assert row[:4] == ["track1", "100.0 s", "80.0 s", "91.0 s ± 1.4 (n=2)"]
    assert row[4:6] == ["+20.0 %", "+9.0 %"]
    assert row[6] == "3 / 0 / 0" and row[-1] == "2 of 40 help ticks"


def test_markdown_and_html_render_every_block(tmp_path: Path) -> None:
    img = plot_completion([("track1", {"no help": (100.0, 3.0), "human help": (80.0, 2.0)})], tmp_path / "t2.png")
    doc = Document("T")
    doc.add(
        Heading("H"),
        Paragraph("a **b** <c> `d`"),
        Table(["x", "y|z"], [["1", "2"]], caption="cap"),
        Image(img, "fig"),
    )
    md = render_markdown(doc, tmp_path)
    assert "| x | y\\|z |" in md and "![fig](t2.png)" in md and "## H" in md
    page = render_html(doc)
    assert "<b>b</b> &lt;c&gt; <code>d</code>" in page
    assert page.count("<table>") == 1 and 'src="data:image/png;base64,' in page
    assert img.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_figures_are_deterministic(tmp_path: Path) -> None:
    a = plot_completion([("t", {"no help": (float(np.pi), 1.0)})], tmp_path / "a.png").read_bytes()
    b = plot_completion([("t", {"no help": (float(np.pi), 1.0)})], tmp_path / "b.png").read_bytes()
    assert a == b
