"""The report's timing pictures: how old each stream's sample was at its grid tick (the synced tables' ``age_*``
columns), each stamped topic's delivery latency on the chair (receive time minus header stamp, for topics whose
stamps are on the chair's clock: sync's diagnostics say which), and the reaction-delay estimate per session
(``info.json``'s ``alignment``) where the dataset has one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.arrays import F64
from ladpipe.report.document import Document, Heading, Image, Paragraph
from ladpipe.report.figures import DelayTrack, plot_alignment, plot_delay_paths, plot_distributions
from ladpipe.report.inputs import ReportInputs, read_output

__all__ = ["alignment_curves", "delay_paths", "delivery_latencies_ms", "sample_ages_ms", "timing_section"]


def sample_ages_ms(synced: Path, sessions: list[str]) -> dict[str, F64]:
    """Per stream, the age (ms) of the sample each tick of ``sessions`` used; NaN where it had none."""
    import pyarrow.parquet as pq

    ages: dict[str, list[F64]] = {}
    for name in sessions:
        path = synced / f"{name}.parquet"
        if not path.is_file():
            continue
        columns = [c for c in pq.read_schema(path).names if c.startswith("age_") and c.endswith("_ns")]
        table = pq.read_table(path, columns=columns)
        for c in columns:
            values = table.column(c).to_numpy(zero_copy_only=False).astype(np.float64) / 1e6
            ages.setdefault(c.removeprefix("age_").removesuffix("_ns"), []).append(values)
    return {k: np.concatenate(v) for k, v in ages.items()}


def delivery_latencies_ms(ingested: Path, synced: Path, sessions: list[str]) -> dict[str, F64]:
    """Per topic stamped on the chair's clock (``<session>.sync.json``: stamped, not remote), receive time minus
    header stamp (ms) of every message the ingest kept."""
    import pyarrow.parquet as pq

    out: dict[str, list[F64]] = {}
    for name in sessions:
        diag_path, ingest_path = synced / f"{name}.sync.json", ingested / name / "ingest.json"
        if not (diag_path.is_file() and ingest_path.is_file()):
            continue
        topics = read_output(diag_path).get("topics") or {}
        files = read_output(ingest_path).get("topics") or {}
        for topic, entry in topics.items():
            clock = (entry or {}).get("clock") or {}
            if not clock.get("stamped") or clock.get("remote") or topic not in files:
                continue
            table = pq.read_table(ingested / name / str(files[topic]["file"]), columns=["log_time_ns", "stamp_ns"])
            log = table.column("log_time_ns").to_numpy(zero_copy_only=False).astype(np.float64)
            stamp = table.column("stamp_ns").to_numpy(zero_copy_only=False).astype(np.float64)
            out.setdefault(topic, []).append((log - stamp) / 1e6)
    return {k: np.concatenate(v) for k, v in sorted(out.items())}


def alignment_curves(info: dict[str, Any]) -> dict[str, tuple[F64, F64, float]]:
    """``info.json``'s ``alignment.sessions`` as (delay_ms, block-CV RMSE, delay used in ms) per session with a
    curve (its own estimate's)."""
    sessions = ((info.get("alignment") or {}).get("sessions") or {}) if isinstance(info, dict) else {}
    out = {}
    for name, entry in sorted(sessions.items()):
        curve = ((entry or {}).get("estimate") or {}).get("curve") or {}
        if curve.get("delay_ms") and curve.get("rmse") and entry.get("delay_ms") is not None:
            out[name] = (np.asarray(curve["delay_ms"], np.float64), np.asarray(curve["rmse"], np.float64),
                         float(entry["delay_ms"]))
    return out


def delay_paths(info: dict[str, Any]) -> dict[str, DelayTrack]:
    """``info.json``'s per-session delay paths (sessions sampled along a delay that varies in time)."""
    sessions = ((info.get("alignment") or {}).get("sessions") or {}) if isinstance(info, dict) else {}
    out = {}
    for name, entry in sorted(sessions.items()):
        path = (entry or {}).get("trajectory") or {}
        if not path.get("t_ns"):
            continue
        t = np.asarray(path["t_ns"], np.float64)
        lo, hi = path["band_ms"]
        truth = path.get("truth_ms")
        out[name] = DelayTrack((t - t[0]) / 1e9, np.asarray(path["delay_ms"], np.float64), np.asarray(lo, np.float64),
                               np.asarray(hi, np.float64), None if truth is None else np.asarray(truth, np.float64))
    return out


def alignment_lines(info: dict[str, Any]) -> list[str]:
    """What the dataset's alignment says in words: each demonstrator's delay and interval, the truth where the
    sessions are simulated, and a warning where a feature carries the target."""
    a = (info.get("alignment") or {}) if isinstance(info, dict) else {}
    if not a:
        return []
    lines = []
    if a.get("mode") == "fixed":
        lines.append(f"Features and target paired with a reaction delay fixed by the protocol: {a.get('delay_ms')} ms.")
    for who, est in sorted((a.get("demonstrators") or {}).items()):
        lo, hi = (est.get("ci_ms") or [None, None])[:2]
        lines.append(f"Demonstrator {who}: reaction delay estimated at {est.get('delay_ms')} ms (95 % block-bootstrap "
                     f"interval {lo}-{hi} ms) on the training sessions {', '.join(est.get('sessions') or [])}; the "
                     "target is taken at the tick, the features that much earlier.")
        varying = est.get("varying") or {}
        if varying.get("chosen") == "varying":
            lines.append(f"Demonstrator {who}'s delay varies in time (cross-validated on the training sessions: "
                         f"RMSE {varying.get('best', {}).get('rmse')} along a path against "
                         f"{varying.get('steady_rmse')} with one delay, sign test z {varying.get('z')}): each of "
                         "their sessions, the test course's too, is paired along its own estimated path.")
    truths = sorted({v["truth_ms"] for v in (a.get("sessions") or {}).values() if v.get("truth_ms") is not None})
    if truths:
        lines.append(f"The simulator's true delay (reaction plus link): {', '.join(f'{t:g}' for t in truths)} ms.")
    if a.get("carries_target"):
        lines.append(f"**Warning: features {', '.join(a['carries_target'])} are built from the target at the same "
                     "instant (this protocol pairs them at the same tick, as the paper did): they carry the target, "
                     "so the RMSEs below overstate what a policy can do on the chair.**")
    return lines


def timing_section(doc: Document, inputs: ReportInputs, info: dict[str, Any], out: Path) -> None:
    """Sample ages per stream over the dataset's sessions (``info`` is the dataset's ``info.json``), and the
    alignment delay curves when present."""
    doc.add(Heading("Timing: sample ages and reaction delay"))
    from ladpipe.dataset.layout import SESSIONS_FILE

    table = inputs.dataset / SESSIONS_FILE
    rows = read_output(table).get("sessions", []) if table.is_file() else []
    ages = sample_ages_ms(inputs.synced, [str(r["session"]) for r in rows])
    if any(np.isfinite(v).any() for v in ages.values()):
        img = plot_distributions(ages, out / "sync_ages.png", xlabel="sample age at the tick (ms)",
                                 title="Age of the sample each grid tick used, per stream")
        doc.add(Image(img, "Sample age per stream at each grid tick (ms): the latest message at or before the "
                           "tick; solid line the median, dashed the 99th percentile."))
    else:
        doc.add(Paragraph(f"No synced tables with sample ages in {inputs.synced}."))
    latencies = delivery_latencies_ms(inputs.ingested, inputs.synced, [str(r["session"]) for r in rows])
    if latencies:
        img = plot_distributions(latencies, out / "latencies.png", xlabel="receive time - header stamp (ms)",
                                 title="Delivery latency per topic stamped on the chair's clock",
                                 ylabel="messages")
        doc.add(Image(img, "Delivery latency per topic (ms): the recorder's receive time minus the message's "
                           "header stamp, for topics stamped on the chair's clock (remote ones are fitted "
                           "by sync's clock model instead)."))
    for line in alignment_lines(info):
        doc.add(Paragraph(line))
    curves = alignment_curves(info)
    if curves:
        img = plot_alignment(curves, out / "alignment.png")
        doc.add(Image(img, "Reaction-delay estimate per session: block-CV RMSE of explaining the demonstrator's "
                           "command from inputs that much earlier, against the delay; dotted, the delay used."))
    paths = delay_paths(info)
    if paths:
        img = plot_delay_paths(paths, out / "delay_paths.png")
        doc.add(Image(img, "Reaction delay along each session where it varies: the estimated path (solid), its "
                           "95 % chunk-bootstrap band (shaded) and, for simulated sessions, the truth (dashed)."))
