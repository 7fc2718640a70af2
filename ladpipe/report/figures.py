"""The report's figures as PNG files (matplotlib, Agg backend): the paper's Figures 3 and 6 and Table II's view."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["TrackTrace", "plot_completion", "plot_paths", "plot_tracks"]

FloatArray = npt.NDArray[np.float64]


def _pyplot() -> Any:
    """matplotlib's pyplot on the Agg backend (imported on first use: the report is the only plotting stage)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"figure.dpi": 100, "font.size": 9, "svg.hashsalt": "ladpipe"})
    return plt


def _save(fig: object, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", metadata={"Software": None})  # type: ignore[attr-defined]
    _pyplot().close(fig)
    return path


@dataclass(frozen=True)
class TrackTrace:
    """Demonstrated and predicted assistance over one test track."""

    track: str
    t_s: FloatArray
    demonstrated: FloatArray
    predicted: dict[str, FloatArray]  # label (e.g. "selected: Autoenc16 x GP-Matern32") -> prediction


def plot_tracks(traces: Sequence[TrackTrace], path: Path, ylabel: str = "angular velocity (rad/s)") -> Path:
    """Figure 3's view: predicted against demonstrated assistance over time, one panel per test track."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(traces), 1, figsize=(10, 2.6 * len(traces)), squeeze=False)
    for ax, tr in zip(axes[:, 0], traces, strict=True):
        ax.plot(tr.t_s, tr.demonstrated, color="black", lw=1.2, label="demonstrated")
        for (label, pred), colour in zip(tr.predicted.items(), ("tab:blue", "tab:orange", "tab:green"), strict=False):
            ax.plot(tr.t_s, pred, color=colour, lw=0.9, label=label)
        ax.set_title(f"test track {tr.track}")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plot_paths(
    *,
    polygons: Sequence[FloatArray],
    paths: Sequence[tuple[FloatArray, FloatArray]],
    points: tuple[FloatArray, FloatArray],
    demonstrated: FloatArray,
    predicted: FloatArray | None,
    path: Path,
    title: str,
) -> Path:
    """Figure 6's view: driven paths over the course map, coloured by |assistance| demonstrated and predicted."""
    plt = _pyplot()
    panels = [("demonstrated", demonstrated)] + ([("predicted", predicted)] if predicted is not None else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 5), squeeze=False)
    vmax = float(np.nanmax(np.abs(np.concatenate([p for _, p in panels])))) or 1.0
    for ax, (label, values) in zip(axes[0], panels, strict=True):
        for poly in polygons:
            closed = np.vstack([poly, poly[:1]])
            ax.fill(closed[:, 0], closed[:, 1], color="0.75", edgecolor="0.3", lw=0.8)
        for x, y in paths:
            ax.plot(x, y, color="0.5", lw=0.5)
        sc = ax.scatter(points[0], points[1], c=np.abs(values), s=6, cmap="inferno_r", vmin=0, vmax=vmax)
        ax.set_aspect("equal")
        ax.set_title(f"{title}: {label} |assistance|")
        fig.colorbar(sc, ax=ax, shrink=0.7, label="rad/s")
    fig.tight_layout()
    return _save(fig, path)


def plot_completion(rows: Sequence[tuple[str, dict[str, float]]], path: Path) -> Path:
    """Table II's view: track completion times per condition (bars grouped by track)."""
    plt = _pyplot()
    conditions = sorted({c for _, d in rows for c in d})
    fig, ax = plt.subplots(figsize=(6, 3.2))
    width = 0.8 / max(len(conditions), 1)
    for i, cond in enumerate(conditions):
        xs = [j + i * width for j in range(len(rows))]
        ax.bar(xs, [d.get(cond, np.nan) for _, d in rows], width=width, label=cond)
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(rows))], [t for t, _ in rows])
    ax.set_ylabel("completion time (s)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)
