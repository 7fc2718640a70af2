"""What the dataset allows: the demonstrator's noise and, for simulated sessions, the achievable floor measured.

The simulator knows the demonstrator's true function. Evaluated on the dataset's own feature rows against its
own targets, it gives the RMSE that no model can beat on these rows: if the rows lost what the demonstrator saw
(misaligned times, the wrong sample), this floor rises far above the noise std and no model comparison means
anything. Real recordings have no truth: their floor is null and the delay curve and residuals stand in.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import polars as pl

from ladpipe.protocol import Protocol

__all__ = ["measured_floor", "noise_floor"]


def noise_floor(rows: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """RMS of the sessions' simulated demonstrator noise (``sim.noise_std``), weighted by rows, per split."""
    per: dict[str, float] = {}
    out: dict[str, Any] = {"source": "sessions.yaml sim.noise_std", "unit": "rad/s", "per_session": per}
    for split in ("train", "test"):
        num = den = 0.0
        for name, r in rows.items():
            sim = r["keys"].get("sim")
            noise = sim.get("noise_std") if isinstance(sim, dict) else None
            if noise is None or r["split"] != split:
                continue
            per[name] = float(noise)
            num += float(noise) ** 2 * r["rows"]
            den += r["rows"]
        if den:
            out[f"rmse_{split}"] = math.sqrt(num / den)
    return out if per else None


def _truth_applies(protocol: Protocol, rows: dict[str, dict[str, Any]]) -> str | None:
    """Why the simulator's 2019 demonstrator function cannot be the truth here (``None`` when it can)."""
    if not rows or not all(isinstance(r["keys"].get("sim"), dict) for r in rows.values()):
        return "not every session comes from the simulator"
    if tuple(protocol.target) != ("assist_ang",) or not {"scan", "gaze_yaw", "user_ang"} <= set(protocol.features):
        return "the simulator's demonstrator function is the 2019 protocol's (scan, gaze, driver -> assist_ang)"
    if protocol.scan_beams != 360 or protocol.scan_directions is not None:
        return "the demonstrator function reads the full 360-bin scan"
    return None


def measured_floor(data: pl.DataFrame, protocol: Protocol, rows: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The noise std per split and, where the sessions are simulated, the true function's RMSE on the rows."""
    noise = noise_floor(rows)
    out: dict[str, Any] = {
        "unit": "rad/s",
        "noise_std": {s: (noise or {}).get(f"rmse_{s}") for s in ("train", "test")},
        "truth_rmse": None,
        "source": None,
    }
    why = _truth_applies(protocol, rows)
    if why is not None:
        out["why_no_truth"] = why
        return out
    from ladpipe.sim import demonstrator_function  # running the simulator's truth, nothing else of it
    from ladpipe.sim.config import DemonstratorConfig

    truth: dict[str, float | None] = {}
    for split in ("train", "test"):
        part = data.filter(pl.col("split") == split)
        if part.height == 0:
            truth[split] = None
            continue
        sq = 0.0
        for name in part.get_column("session").unique(maintain_order=True).to_list():
            rows_s = part.filter(pl.col("session") == name)
            cfg = rows[name]["keys"]["sim"].get("demonstrator")
            f = demonstrator_function(
                np.asarray(rows_s.get_column("scan").to_numpy(), dtype=np.float64).reshape(rows_s.height, -1),
                rows_s.get_column("gaze_yaw").to_numpy(),
                rows_s.get_column("user_ang").to_numpy(),
                DemonstratorConfig(**cfg) if isinstance(cfg, dict) else DemonstratorConfig(),
            )
            r = f - rows_s.get_column("assist_ang").to_numpy()
            sq += float(np.sum(r * r))
        truth[split] = math.sqrt(sq / part.height)
    out["truth_rmse"] = truth
    out["source"] = "ladpipe.sim.demonstrator_function on the dataset's own rows"
    return out
