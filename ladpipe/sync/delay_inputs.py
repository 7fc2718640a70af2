"""What the reaction-delay estimate (:mod:`ladpipe.sync.alignment`) needs from one loaded session: the
demonstrator's command at its own message times, the scalar features it may react to, and each scanner's scans
pooled into sectors, all on the session's clock. Built from :func:`ladpipe.sync.session.load_session`'s streams
before any session is sampled, since the delay is estimated over every session first."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import polars as pl
import pyarrow.parquet as pq

from ladpipe.errors import FormatError
from ladpipe.runtime.features import ScannerGeometry, invert, merge_scans, reduce_directions
from ladpipe.runtime.sampling import DELAYED
from ladpipe.sync.alignment import DelayInputs
from ladpipe.sync.plan import gaze_codes
from ladpipe.sync.session import MERGE_BATCH

if TYPE_CHECKING:
    from ladpipe.sync.session import LoadedSession, _Stream

__all__ = ["DELAY_SECTORS", "delay_inputs"]

#: Sectors the scan is pooled into for the delay estimate (15 degrees each).
DELAY_SECTORS = 24


def delay_inputs(loaded: LoadedSession) -> DelayInputs | None:
    """What the delay estimate needs from this session (``None`` without a demonstrator stream): the target
    at the demonstrator's message times, the scalar features it may react to (not those built from the target),
    and each scanner's scans pooled into sectors."""
    protocol = loaded.protocol
    target = loaded.target_stream()
    if target is None:
        return None
    by_column = {c: s for s in loaded.streams if s.role != "scans" for c in s.plan.columns}
    missing = [c for c in protocol.target if c not in by_column]
    if missing:
        return None
    target_t = target.times
    y = np.stack([_values(by_column[c], c) for c in protocol.target], axis=1)
    derived = {c for s in loaded.streams if s.role in protocol.target_derived for c in s.plan.columns}
    scalars: dict[str, tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], int]] = {}
    usable: dict[str, npt.NDArray[np.bool_]] = {}
    for name in protocol.features:
        s = by_column.get(name)
        if s is None or name in derived or s.plan.when != DELAYED:
            continue
        v = s.frame.get_column(name).cast(pl.Float64).to_numpy()
        max_age = s.plan.max_age_ns
        if name == "gaze_yaw" and loaded.plan.gaze is not None:
            rule = loaded.plan.gaze
            usable[name] = gaze_codes(rule, s.frame, None) == 0
            max_age = rule.max_age_ns
        scalars[name] = (s.times, v, max_age)
    sectors = []
    if "scan" in protocol.features:
        for s in loaded.streams:
            if s.role == "scans":
                pooled = _scan_sectors(s, loaded.geometry[s.topic], protocol.scan_beams)
                sectors.append((s.times, pooled, s.plan.max_age_ns))
    return DelayInputs(target_t, y, scalars, usable, sectors)


def _values(stream: _Stream, column: str) -> npt.NDArray[np.float64]:
    """``column`` of ``stream`` at each of its messages, NaN where null."""
    return stream.frame.get_column(column).cast(pl.Float64).fill_null(np.nan).to_numpy()


def _scan_sectors(stream: _Stream, geometry: ScannerGeometry, beams: int) -> npt.NDArray[np.float64]:
    """One scanner's every scan, merged alone into the base frame, inverted and pooled into sectors (the
    merged scan's sectors are the scanners' sector-wise maxima)."""
    rows = stream.frame.get_column("_idx").to_numpy().astype(np.int64)
    out = np.zeros((rows.size, DELAY_SECTORS), dtype=np.float64)
    pf = pq.ParquetFile(stream.path)
    offset = 0
    order = np.empty(pf.metadata.num_rows, dtype=np.int64)
    order[rows] = np.arange(rows.size)
    for batch in pf.iter_batches(columns=["ranges"], batch_size=MERGE_BATCH):
        col = batch.column(0)
        values = np.asarray(col.flatten().to_numpy(zero_copy_only=False), dtype=np.float32)
        m = len(col)
        if values.size != m * geometry.n_beams:
            raise FormatError(
                f"scans change width (expected {geometry.n_beams} readings each)",
                path=stream.path,
                fix="one LaserScan topic must keep its beam count",
            )
        merged = np.atleast_2d(merge_scans([values.reshape(m, geometry.n_beams)], [geometry], beams))
        out[order[offset : offset + m]] = reduce_directions(invert(merged), DELAY_SECTORS)
        offset += m
    return out
