"""The report's figures as PNG files (matplotlib, Agg backend): the paper's Figures 3 and 6 and Table II's view."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.arrays import F64

__all__ = [
    "DelayTrack",
    "TrackTrace",
    "broken_at_gaps",
    "plot_alignment",
    "plot_completion",
    "plot_delay_paths",
    "plot_distributions",
    "plot_grid",
    "plot_paths",
    "plot_tracks",
]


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
    t_s: F64
    demonstrated: F64
    predicted: dict[str, F64]  # label (e.g. "selected: Autoenc16 x GP-Matern32") -> prediction


def broken_at_gaps(t: F64, *series: F64) -> tuple[F64, ...]:
    """``t`` and ``series`` with a NaN row inserted wherever ticks are missing (a step over 1.5 x the usual one),
    so a line plot shows the gap instead of a straight line across it."""
    t = np.asarray(t, dtype=np.float64)
    steps = np.diff(t)
    if not steps.size:
        return (t, *(np.asarray(v, dtype=np.float64) for v in series))
    at = np.flatnonzero(steps > 1.5 * float(np.median(steps))) + 1
    return tuple(np.insert(np.asarray(v, dtype=np.float64), at, np.nan) for v in (t, *series))


def plot_tracks(traces: Sequence[TrackTrace], path: Path, ylabel: str = "angular velocity (rad/s)") -> Path:
    """Figure 3's view: predicted against demonstrated assistance over time, one panel per test track; lines
    break where ticks were dropped (gaze failures)."""
    plt = _pyplot()
    fig, axes = plt.subplots(len(traces), 1, figsize=(10, 2.6 * len(traces)), squeeze=False)
    for ax, tr in zip(axes[:, 0], traces, strict=True):
        same: dict[bytes, list[str]] = {}  # one line per distinct prediction: the best cell may be the baseline
        for label, pred in tr.predicted.items():
            same.setdefault(np.asarray(pred, np.float64).tobytes(), []).append(label)
        labels = [" = ".join(group) for group in same.values()]
        firsts = [group[0] for group in same.values()]
        t, demo, *preds = broken_at_gaps(tr.t_s, tr.demonstrated, *(tr.predicted[k] for k in firsts))
        ax.plot(t, demo, color="black", lw=1.2, label="demonstrated")
        for label, pred, colour in zip(labels, preds, ("tab:blue", "tab:orange", "tab:green"), strict=False):
            ax.plot(t, pred, color=colour, lw=0.9, label=label)
        ax.set_title(f"test track {tr.track}")
        ax.set_xlabel("time since the track's first tick (s)")
        ax.set_ylabel(ylabel)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plot_paths(
    *,
    polygons: Sequence[F64],
    paths: Sequence[tuple[F64, F64]],
    points: tuple[F64, F64],
    demonstrated: F64,
    predicted: F64 | None,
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
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"{title}: {label} |assistance|")
        fig.colorbar(sc, ax=ax, shrink=0.7, label="rad/s")
    fig.tight_layout()
    return _save(fig, path)


def plot_completion(rows: Sequence[tuple[str, dict[str, tuple[float, float]]]], path: Path) -> Path:
    """Table II's view: track completion times per condition, bars grouped by track, error bars one sample
    standard deviation over the repeated runs; the legend sits beside the axes so it hides no bar."""
    plt = _pyplot()
    conditions = list(dict.fromkeys(c for _, d in rows for c in d))
    fig, ax = plt.subplots(figsize=(7, 3.2))
    width = 0.8 / max(len(conditions), 1)
    for i, cond in enumerate(conditions):
        xs = [j + i * width for j in range(len(rows))]
        means = [d.get(cond, (np.nan, np.nan))[0] for _, d in rows]
        stds = [d.get(cond, (np.nan, np.nan))[1] for _, d in rows]
        ax.bar(xs, means, width=width, yerr=stds, capsize=3, label=cond)
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(rows))], [t for t, _ in rows])
    ax.set_xlabel("test track")
    ax.set_ylabel("completion time (s)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def plot_grid(rows: Sequence[dict[str, Any]], path: Path, *, best: str | None, baseline: str | None,
              unit: str) -> Path:
    """Table I as a heat map: test RMSE per reducer (rows) x model (columns), each cell annotated with its value
    and 95 % block-bootstrap interval; the best cell boxed, the baseline marked with a dagger."""
    plt = _pyplot()
    reducers = list(dict.fromkeys(str(r["reducer"]) for r in rows))
    models = list(dict.fromkeys(str(r["model"]) for r in rows))
    grid = np.full((len(reducers), len(models)), np.nan)
    for r in rows:
        if r.get("test_rmse") is not None:
            grid[reducers.index(str(r["reducer"])), models.index(str(r["model"]))] = float(r["test_rmse"])
    fig, ax = plt.subplots(figsize=(2.4 + 1.5 * len(models), 1.4 + 0.55 * len(reducers)))
    image = ax.imshow(grid, cmap="viridis_r", aspect="auto")
    for r in rows:
        i, j = reducers.index(str(r["reducer"])), models.index(str(r["model"]))
        if r.get("test_rmse") is None:
            continue
        lo, hi = r.get("test_rmse_ci_low"), r.get("test_rmse_ci_high")
        text = f"{float(r['test_rmse']):.3f}" + ("†" if r["cell"] == baseline else "")
        text += f"\n[{float(lo):.3f}, {float(hi):.3f}]" if lo is not None and hi is not None else ""
        ax.text(j, i, text, ha="center", va="center", fontsize=7, color="white" if grid[i, j] > np.nanmean(grid)
                else "black", fontweight="bold" if r["cell"] == best else "normal")
        if r["cell"] == best:
            ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="red", lw=2))
    ax.set_xticks(range(len(models)), models, rotation=30, ha="right")
    ax.set_yticks(range(len(reducers)), reducers)
    ax.set_xlabel("model")
    ax.set_ylabel("reducer")
    fig.colorbar(image, ax=ax, label=f"test RMSE ({unit})")
    fig.tight_layout()
    return _save(fig, path)


def plot_distributions(samples: dict[str, F64], path: Path, *, xlabel: str, title: str,
                       ylabel: str = "ticks") -> Path:
    """One histogram per named sample set (e.g. each stream's sample age), with its median and 99th percentile
    marked."""
    plt = _pyplot()
    names = [k for k, v in samples.items() if np.isfinite(v).any()]
    cols = min(max(len(names), 1), 4)
    rows = -(-max(len(names), 1) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.0 * cols, 2.4 * rows + 0.4), squeeze=False)
    for ax in axes.flat[len(names):]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, names, strict=False):
        values = samples[name][np.isfinite(samples[name])]
        ax.hist(values, bins=40, color="tab:blue")
        for q, style in ((50, "-"), (99, "--")):
            ax.axvline(float(np.percentile(values, q)), color="black", ls=style, lw=0.8, label=f"p{q}")
        ax.set_title(name, fontsize=8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


@dataclass(frozen=True)
class DelayTrack:
    """One session's delay path for the figure: knot times (s into the session), delay, band, truth (ms)."""

    t_s: F64
    delay_ms: F64
    lo_ms: F64
    hi_ms: F64
    truth_ms: F64 | None


def plot_alignment(curves: dict[str, tuple[F64, F64, float]], path: Path) -> Path:
    """The reaction-delay estimate per session: alignment score against the delay tried, the chosen delay marked."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for name, (delay_ms, score, chosen_ms) in curves.items():
        (line,) = ax.plot(delay_ms, score, lw=1.0, label=name)
        ax.axvline(chosen_ms, color=line.get_color(), ls=":", lw=0.8)
    ax.set_xlabel("features delayed by (ms)")
    ax.set_ylabel("block-CV RMSE of the command (target units)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=6)
    fig.tight_layout()
    return _save(fig, path)


def plot_delay_paths(paths: dict[str, DelayTrack], path: Path) -> Path:
    """Each session's reaction delay along the session: the estimated path, its band, and the truth if known."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.2))
    for name, track in paths.items():
        (line,) = ax.plot(track.t_s, track.delay_ms, lw=1.0, label=name)
        ax.fill_between(track.t_s, track.lo_ms, track.hi_ms, color=line.get_color(), alpha=0.2, lw=0)
        if track.truth_ms is not None:
            ax.plot(track.t_s, track.truth_ms, color=line.get_color(), ls="--", lw=0.8)
    ax.set_xlabel("time into the session (s)")
    ax.set_ylabel("reaction delay (ms)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=6)
    fig.tight_layout()
    return _save(fig, path)
