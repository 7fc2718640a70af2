"""Exact tests of the report's tables and documents on hand-built inputs."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.protocol import load_protocol
from ladpipe.report import Document, grid_table, render_html, render_markdown, table2_table
from ladpipe.report.document import Heading, Image, Paragraph, Table
from ladpipe.report.figures import plot_completion
from ladpipe.trials import TrialFigures
from ladpipe.trials.table import _rows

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


BASE = TrialFigures(
    session="", track="track1", condition="nohelp", day=1, start_ns=0, finish_ns=0, finished=True,
    completion_s=None, path_m=50.0, clearance_min_m=0.4, clearance_mean_m=0.9, safety_stops=None,
    collisions=None, help_requests=0, fallbacks=None, help_ticks=None, jerk_rms=2.0, jerk_topic="/cmd_vel",
)


def _trial(session: str, condition: str, completion: float, **figures: Any) -> TrialFigures:
    return dataclasses.replace(BASE, session=session, condition=condition, completion_s=completion, **figures)


def test_table2_from_trial_rows() -> None:
    trials = [
        _trial("nh", "nohelp", 100.0),
        _trial("d", "human", 80.0, help_requests=5),
        _trial("p1", "policy", 90.0, fallbacks=2, help_ticks=40),
        _trial("p2", "policy", 92.0, fallbacks=4, help_ticks=60),
    ]
    t = table2_table(_rows(trials, load_protocol("generalisation-2019")))
    assert t.header[:5] == ["track", "condition", "trials", "completion (s)", "improvement [95 % CI]"]
    assert [r[1] for r in t.rows] == ["no help", "human help", "machine help"]
    assert t.rows[0][2:5] == ["1", "100.0", "–"]
    assert t.rows[1][4] == "+20.0 % [+20.0 %, +20.0 %]" and t.rows[1][8] == "5"
    assert t.rows[2][2:4] == ["2", "91.0 ± 1.4"] and t.rows[2][4].startswith("+9.0 % [")
    assert t.rows[2][11] == "3.0 ± 1.4 (of 100 help ticks)" and t.rows[0][9] == "–"
    assert "/cmd_vel" in (t.caption or "")
    later = [dataclasses.replace(x, day=2) for x in trials[:2]]
    two_days = table2_table(_rows([*trials, *later], load_protocol("generalisation-2019")))
    assert [r[0] for r in two_days.rows] == ["track1 (day 1)"] * 3 + ["track1 (day 2)"] * 2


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
