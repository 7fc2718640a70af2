"""The synced table's Arrow schema (``schemas/synced.schema.json`` describes the same, versioned)."""

from __future__ import annotations

import pyarrow as pa

from ladpipe.protocol import ROLES

__all__ = ["AGE_ROLES", "KEY_COLUMNS", "STREAM_COLUMNS", "SYNCED_META_KEY", "SYNCED_VERSION", "synced_schema"]

SYNCED_VERSION = 2
SYNCED_META_KEY = b"ladpipe.synced"
#: Roles with an ``age_<role>_ns`` column (every stream role; null where the protocol has no such role).
AGE_ROLES = tuple(r for r in ROLES if r != "tf_static")
KEY_COLUMNS: tuple[tuple[str, pa.DataType], ...] = (
    ("session", pa.string()),
    ("course", pa.string()),
    ("day", pa.int64()),
    ("driver", pa.string()),
    ("demonstrator", pa.string()),
    ("role", pa.string()),
    ("track", pa.string()),
    ("lap", pa.int64()),
)
_VALUES: tuple[tuple[str, pa.DataType], ...] = (
    ("min_range", pa.float32()),
    ("gaze_yaw", pa.float64()),
    ("gaze_confidence", pa.float64()),
    ("gaze_valid", pa.bool_()),
    ("gaze_ok", pa.bool_()),
    ("user_lin", pa.float64()),
    ("user_ang", pa.float64()),
    ("assist_lin", pa.float64()),
    ("assist_ang", pa.float64()),
    ("help", pa.bool_()),
    ("joint_lin", pa.float64()),
    ("joint_ang", pa.float64()),
    ("x", pa.float64()),
    ("y", pa.float64()),
    ("yaw", pa.float64()),
)

#: Value columns taken from the resampled streams (``min_range`` and ``gaze_ok`` are derived), in table order.
STREAM_COLUMNS = tuple(name for name, _ in _VALUES if name not in ("min_range", "gaze_ok"))


def synced_schema(beams: int = 360) -> pa.Schema:
    """Columns in order: ``t_ns``, ``features_t_ns``, session keys, ``scan`` (inverted, 0 = no return), values,
    stream ages."""
    fields = [pa.field("t_ns", pa.int64(), nullable=False)]
    # when the delayed streams (the features) were sampled for the tick: at or before it, by the reaction delay
    fields.append(pa.field("features_t_ns", pa.int64(), nullable=False))
    fields += [pa.field(n, t) for n, t in KEY_COLUMNS]
    fields.append(pa.field("scan", pa.list_(pa.float32(), beams)))
    fields += [pa.field(n, t) for n, t in _VALUES]
    fields += [pa.field(f"age_{r}_ns", pa.int64()) for r in AGE_ROLES]
    return pa.schema(fields)
