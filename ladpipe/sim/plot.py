"""A PNG per session: the course, the driven path, where help was requested, and the goals."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Polygon

from ladpipe.io import atomic_path
from ladpipe.sim.course import Course
from ladpipe.sim.engine import Trace

__all__ = ["plot_session"]


def plot_session(trace: Trace, course: Course, dest: Path) -> Path:
    """Draw ``trace`` on ``course`` into ``dest`` (PNG, no timestamps in the metadata), in matplotlib's default
    style whatever this process set before (the report's figures change rcParams), so the bytes depend on the
    session only, not on what ran earlier in the process or which worker drew it."""
    with matplotlib.style.context("default"):
        return _plot_session(trace, course, dest)


def _plot_session(trace: Trace, course: Course, dest: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 6), dpi=100)
    for poly in course.polygons:
        ax.add_patch(Polygon(poly, closed=True, facecolor="0.55", edgecolor="0.2", linewidth=0.6))
    xy = trace.pose[:, :2]
    ax.plot(xy[:, 0], xy[:, 1], color="tab:blue", linewidth=0.8, label="driven path")
    if trace.help.any():
        h = xy[trace.help]
        ax.scatter(h[:, 0], h[:, 1], s=3, color="tab:red", label="help requested", zorder=3)
    for number, (gx, gy) in sorted(course.goals.items()):
        ax.scatter([gx], [gy], marker="*", s=120, color="gold", edgecolor="k", zorder=4)
        ax.annotate(str(number), (gx, gy), xytext=(5, 5), textcoords="offset points", fontsize=9)
    ax.scatter([xy[0, 0]], [xy[0, 1]], marker="o", color="green", zorder=5, label="start")
    x0, y0, x1, y1 = course.bounds
    ax.set_xlim(x0 - 0.5, x1 + 0.5)
    ax.set_ylim(y0 - 0.5, y1 + 0.5)
    ax.set_aspect("equal")
    t = trace.truth
    share = (
        f"help {100 * t['help_share']:.0f} %"
        if t.get("help_share") is not None
        else f"assistant engaged {100 * t.get('assist_engaged_share', 0.0):.0f} %"
    )
    ax.set_title(
        f"{trace.spec.id} (course {course.name}): {t['duration_s']:.0f} s, {share}, {t['goals_reached']} goals",
        fontsize=10,
    )
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    with atomic_path(dest) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": None})
        tmp.chmod(0o644)
    plt.close(fig)
    return dest
