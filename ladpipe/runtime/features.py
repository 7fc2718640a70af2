"""The feature transform, once: scanner merge, cleaning/inversion, and the feature vector.

The pipeline (``ladpipe.sync``) and the wheelchair (``ladpipe.runtime``) both call these functions, so training
and deployment can never disagree. numpy only.

Conventions. The merged scan has ``beams`` bins around the chair's base frame; bin ``i`` covers yaw angles
``[-pi + i*w, -pi + (i+1)*w)`` with ``w = 2*pi/beams`` (bin 0 points backwards, bin beams/2 straight ahead, angles
counter-clockwise, REP 103). Each beam's hit point is transformed by its scanner's mount pose and binned by its
angle seen from the base origin; a bin keeps its nearest return (range measured from the base origin). Readings
that are NaN (inside the chair's footprint), Inf (no return) or outside [range_min, range_max] are no return.
Cleaning is the paper's: NaN becomes Inf, then every reading is inverted, so near obstacles are large and
missing returns are 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["ScannerGeometry", "bin_angles", "invert", "merge_scans"]

FloatArray = npt.NDArray[np.floating]


@dataclass(frozen=True)
class ScannerGeometry:
    """A LaserScan's beam layout and its mount pose in the base frame (x, y in m, yaw in rad)."""

    angle_min: float
    angle_increment: float
    n_beams: int
    range_min: float
    range_max: float
    mount_x: float
    mount_y: float
    mount_yaw: float

    def beam_angles(self) -> npt.NDArray[np.float64]:
        return self.angle_min + self.angle_increment * np.arange(self.n_beams, dtype=np.float64)


def bin_angles(beams: int = 360) -> npt.NDArray[np.float64]:
    """Centre angle (rad, base frame) of each merged bin."""
    width = 2.0 * np.pi / beams
    return -np.pi + width * (np.arange(beams, dtype=np.float64) + 0.5)


def merge_scans(
    ranges: list[FloatArray], geometry: list[ScannerGeometry], beams: int = 360
) -> npt.NDArray[np.float32]:
    """Merge scans into ``(n, beams)`` ranges from the base origin (Inf where no bin has a return).

    ``ranges[k]`` is an ``(n, n_beams_k)`` array (or one ``(n_beams_k,)`` scan) of scanner ``k``'s readings at the
    same ``n`` instants; ``geometry[k]`` is its layout and mount.
    """
    if len(ranges) != len(geometry) or not ranges:
        raise ValueError("merge_scans needs one geometry per scanner and at least one scanner")
    single = np.ndim(ranges[0]) == 1
    arrays = [np.atleast_2d(np.asarray(r, dtype=np.float64)) for r in ranges]
    n = arrays[0].shape[0]
    out = np.full(n * beams, np.inf, dtype=np.float64)
    width = 2.0 * np.pi / beams
    rows = np.arange(n, dtype=np.int64)[:, None] * beams
    for r, g in zip(arrays, geometry, strict=True):
        if r.shape != (n, g.n_beams):
            raise ValueError(f"scan shape {r.shape} does not match ({n}, {g.n_beams})")
        valid = np.isfinite(r) & (r >= g.range_min) & (r <= g.range_max)
        rr = np.where(valid, r, 0.0)
        theta = g.mount_yaw + g.beam_angles()
        px = g.mount_x + rr * np.cos(theta)
        py = g.mount_y + rr * np.sin(theta)
        dist = np.hypot(px, py)
        idx = np.floor((np.arctan2(py, px) + np.pi) / width).astype(np.int64) % beams
        flat = (rows + idx)[valid]
        np.minimum.at(out, flat, dist[valid])
    merged = out.reshape(n, beams).astype(np.float32)
    return merged[0] if single else merged


def invert(ranges: FloatArray) -> npt.NDArray[np.float32]:
    """The paper's cleaning: NaN -> Inf, then 1/r (Inf -> 0). Non-positive ranges count as no return."""
    r = np.asarray(ranges, dtype=np.float32)
    r = np.where(np.isnan(r) | (r <= 0), np.float32(np.inf), r)
    with np.errstate(divide="ignore"):
        return (np.float32(1.0) / r).astype(np.float32)
