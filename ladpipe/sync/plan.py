"""A protocol compiled once into its causal sampling plan (``ladpipe.runtime.sampling.SamplingPlan``).

Every stream role the protocol names becomes one :class:`StreamPlan`: its topics, the synced columns it gives
(field expressions: ``ladpipe.sync.streams``' defaults by message type, or the protocol's own mapping), its
maximum age (integer nanoseconds, rounded here once), and when it is taken; the gaze filter becomes the plan's
:class:`~ladpipe.runtime.sampling.GazeRule`. The demonstrator's own streams (the target) and the help button (the state
that weights a demonstration) are taken at the tick; everything the demonstrator reacted to is taken as of the
tick minus the reaction delay. Sync executes this plan; the artifact carries it so the chair samples alike.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import polars as pl

from ladpipe.protocol import Protocol
from ladpipe.runtime.fields import join_candidates
from ladpipe.runtime.sampling import AT_TICK, DELAYED, GazeRule, SamplingPlan, StreamPlan
from ladpipe.sync.streams import ROLE_FIELDS, SCAN_FIELDS

__all__ = ["DEFAULT_MAX_AGE_MS", "DEFAULT_STATE_MAX_AGE_MS", "compile_plan", "gaze_codes"]

DEFAULT_MAX_AGE_MS = 100.0
DEFAULT_STATE_MAX_AGE_MS = 1000.0


def _max_age_ms(protocol: Protocol, role: str) -> float:
    default = DEFAULT_STATE_MAX_AGE_MS if role in protocol.states else DEFAULT_MAX_AGE_MS
    return protocol.max_age_ms.get(role, default)


def compile_plan(protocol: Protocol, delay_ns: int = 0) -> SamplingPlan:
    """The protocol's sampling plan, with ``delay_ns`` applied to the streams the demonstrator reacted to."""
    at_tick = {*protocol.demonstrator_roles, "help"}
    streams: list[StreamPlan] = []
    for role in protocol.stream_roles():
        spec = SCAN_FIELDS if role == "scans" else ROLE_FIELDS[role]
        topics = protocol.scan_topics if role == "scans" else (protocol.topic(role),)
        columns = {c: join_candidates(paths) for c, paths in spec.columns.items()}
        mapped = protocol.mappings.get(role, {})
        if role == "odom" and "yaw" in mapped:  # a mapped heading replaces the quaternion
            columns = {c: e for c, e in columns.items() if not c.startswith("_q")}
        columns.update(mapped)
        streams.append(
            StreamPlan(
                role=role,
                topics=topics,
                columns=columns,
                max_age_ns=round(_max_age_ms(protocol, role) * 1e6),
                when=AT_TICK if role in at_tick else DELAYED,
                state=role in protocol.states,
            )
        )
    gaze = (
        GazeRule(max_age_ns=round(protocol.gaze_max_age_ms * 1e6), min_confidence=protocol.gaze_min_confidence)
        if "gaze" in protocol.topics
        else None
    )
    return SamplingPlan(period_ns=protocol.period_ns, streams=tuple(streams), delay_ns=int(delay_ns), gaze=gaze)


def gaze_codes(rule: GazeRule, frame: pl.DataFrame, age_ns: pl.Series | None) -> npt.NDArray[np.int8]:
    """:meth:`GazeRule.reasons` over a frame's ``gaze_yaw``, ``gaze_valid`` and ``gaze_confidence`` columns
    (synced or ingested): a null yaw is invalid, a null ``valid`` flag valid, a null confidence not reported
    (confident); a null age (``age_ns`` given) is no estimate at all."""
    present = None if age_ns is None else age_ns.is_not_null().to_numpy()
    age = None if age_ns is None else age_ns.fill_null(0).cast(pl.Int64).to_numpy()
    return rule.reasons(
        frame.get_column("gaze_yaw").cast(pl.Float64).fill_null(math.nan).to_numpy(),
        frame.get_column("gaze_valid").cast(pl.Boolean).fill_null(True).to_numpy(),
        frame.get_column("gaze_confidence").cast(pl.Float64).fill_null(math.inf).to_numpy(),
        age,
        present,
    )
