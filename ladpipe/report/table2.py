"""Table II: track completion times and the other trial figures per track and condition, measured from the trials'
logs (:mod:`ladpipe.trials`), with the improvement over no help and the simulator's cross-check."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ladpipe.errors import LadpipeError
from ladpipe.params import load_params
from ladpipe.report.document import Document, Heading, Image, Paragraph, Table
from ladpipe.report.figures import plot_completion
from ladpipe.report.formatting import pct
from ladpipe.report.inputs import ReportInputs

__all__ = ["table2_section", "table2_table"]


_CONDITIONS = {"nohelp": "no help", "human": "human help", "policy": "machine help"}
#: The report.json key of each help condition's improvement (``completion_improvement_<key>_<track>``).
_METRIC_KEYS = {"human": "demonstrator", "policy": "policy"}
#: Figures that count events per trial.
_COUNTS = ("help_requests", "safety_stops", "collisions", "fallbacks")


def _spread(row: Mapping[str, Any], name: str, digits: int = 2) -> str:
    """``mean ± std`` of a figure over a row's trials; a count that is the same in every trial as a whole
    number."""
    mean, std = row.get(f"{name}_mean"), row.get(f"{name}_std")
    if mean is None:
        return "–"
    if name in _COUNTS and not std and float(mean).is_integer():
        return str(int(mean))
    return f"{mean:.{digits}f}" + (f" ± {std:.{digits}f}" if std and row.get("n", 0) > 1 else "")


def _improvement(row: Mapping[str, Any]) -> str:
    if row.get("improvement") is None:
        return "–"
    return f"{pct(row['improvement'])} [{pct(row['improvement_low'])}, {pct(row['improvement_high'])}]"


def table2_table(rows: Sequence[Mapping[str, Any]]) -> Table:
    """Table II from :func:`ladpipe.trials.trials_table` rows: per track and condition, the trials' completion
    time, the improvement over no help, path, clearance, help requests, safety events, fallbacks and jerk."""
    header = ["track", "condition", "trials", "completion (s)", "improvement [95 % CI]", "path (m)",
              "min clearance (m)", "mean clearance (m)", "help requests", "safety stops", "collisions",
              "fallbacks", "angular jerk (rad/s³)"]
    body = []
    days = len({r.get("day") for r in rows}) > 1
    for r in rows:
        completion = _spread(r, "completion_s", 1)
        fb = _spread(r, "fallbacks", 1)
        if r.get("help_ticks") is not None and fb != "–":
            fb = f"{fb} (of {r['help_ticks']} help ticks)"
        body.append(
            [
                f"{r['track']} (day {r['day']})" if days else str(r["track"]),
                _CONDITIONS.get(str(r["condition"]), str(r["condition"])),
                f"{r['finished']} of {r['n']}" if r["finished"] != r["n"] else str(r["n"]),
                completion,
                _improvement(r),
                _spread(r, "path_m", 1),
                _spread(r, "clearance_min_m"),
                _spread(r, "clearance_mean_m"),
                _spread(r, "help_requests", 1),
                _spread(r, "safety_stops", 1),
                _spread(r, "collisions", 1),
                fb,
                _spread(r, "jerk_rms"),
            ]
        )
    jerk = next((r.get("jerk_topic") for r in rows if r.get("jerk_topic")), None)
    return Table(
        header,
        body,
        caption="Per track and condition, over the recorded trials (mean ± sample std; trials: finished of "
        "run where not all finished): completion time; improvement = 1 - mean / mean without help on the same "
        "track and day, with its seeded 95 % bootstrap interval; odometry path length; the merged scan's nearest "
        "return (minimum and mean over the grid's ticks); rising edges of help, safety-stop and collision topics (– "
        "where not recorded); the policy's fallbacks while help was held; the RMS angular jerk of "
        + (f"{jerk} (the executed command)." if jerk else "the command."),
    )


def table2_section(doc: Document, inputs: ReportInputs, out: Path, summary: dict[str, Any]) -> None:
    """Table II from the closed-loop trials' manifest (the sessions manifest where there is none), measured as
    ``params.yaml``'s protocol says; each improvement and the cross-check go into ``summary``."""
    from ladpipe.protocol import load_protocol
    from ladpipe.trials import cross_check, trials_table

    doc.add(Heading("Track completion times (Table II)"))
    source = inputs.closed_loop if inputs.closed_loop.exists() else inputs.sessions
    if not source.exists():
        doc.add(Paragraph(f"No sessions manifest at {inputs.sessions}."))
        return
    try:
        protocol = load_protocol(load_params(inputs.params).protocol)
        table = trials_table([source], protocol)
    except LadpipeError as err:
        doc.add(Paragraph(f"No Table II: {err.line()}"))
        return
    rows = table.rows
    conditions = {str(r["condition"]) for r in rows}
    doc.add(
        Paragraph(
            f"From the logs of the {len(table.trials)} trials in {source} (each session's `condition`), measured "
            f"as protocol {protocol.name} says (its `trials` section: start {protocol.trials.start.kind}, finish "
            f"{protocol.trials.finish.kind})."
            + ("" if "policy" in conditions else " No machine-help trials (the closed-loop stage writes "
               f"{inputs.closed_loop}).")
        )
    )
    doc.add(table2_table(rows))
    check = cross_check(table, [source])
    if check is not None:
        doc.add(
            Paragraph(
                f"Cross-check: the log-derived completion times of {check['n']} simulated trials differ from the "
                f"simulator's own by at most {check['max_abs_diff_s']:.2f} s."
            )
        )
        summary["completion_vs_sim_max_abs_diff_s"] = check["max_abs_diff_s"]
    days = len({r["day"] for r in rows}) > 1
    for r in rows:
        key = _METRIC_KEYS.get(str(r["condition"]))
        if key is not None and r.get("improvement") is not None:
            name = f"completion_improvement_{key}_{r['track']}" + (f"_day{r['day']}" if days else "")
            summary[name] = r["improvement"]
            summary[f"{name}_low"], summary[f"{name}_high"] = r["improvement_low"], r["improvement_high"]
    groups = list(dict.fromkeys((str(r["track"]), int(r["day"])) for r in rows if r["track"] != "all"))
    bars = [
        (
            f"{track} (day {day})" if days else track,
            {
                _CONDITIONS.get(str(r["condition"]), str(r["condition"])): (
                    float(r["completion_s_mean"]), float(r.get("completion_s_std") or 0.0)
                )
                for r in rows
                if (r["track"], r["day"]) == (track, day) and r.get("completion_s_mean") is not None
            },
        )
        for track, day in groups
    ]
    img = plot_completion(bars, out / "table2.png")
    doc.add(Image(img, "Track completion times per condition (mean; error bars one sample standard deviation "
                       "over the repeated trials)."))


