"""The feature transform, once: scanner merge, cleaning/inversion, and the feature vector.

The pipeline (``ladpipe.sync``) and the wheelchair (``ladpipe.runtime``) both call these functions, so
training
and deployment can never disagree. numpy only.

Conventions. The merged scan has ``beams`` bins around the chair's base frame; bin ``i`` covers yaw angles
``[-pi + i*w, -pi + (i+1)*w)`` with ``w = 2*pi/beams`` (bin 0 points backwards, bin beams/2 straight ahead,
angles
counter-clockwise, REP 103). Each beam's hit point is transformed by its scanner's mount pose and binned by
its
angle seen from the base origin; a bin keeps its nearest return (range measured from the base origin).
Readings
that are NaN (inside the chair's footprint), Inf (no return) or outside [range_min, range_max] are no return.
Cleaning is the paper's: NaN becomes Inf, then every reading is inverted, so near obstacles are large and
missing returns are 0.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import AnyFloat

__all__ = [
    "MAX_SCANNER_BEAMS",
    "FeatureSpec",
    "ScannerGeometry",
    "bin_angles",
    "feature_matrix",
    "feature_vector",
    "geometry_problem",
    "has_reading",
    "invert",
    "merge_scans",
    "reduce_directions",
]


#: The most beams one LaserScan may have (real scanners give a few thousand): checked before a scanner's
#: readings are gathered, so a bogus scan cannot ask for unbounded memory.
MAX_SCANNER_BEAMS = 16_384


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


def geometry_problem(g: ScannerGeometry) -> str | None:
    """Why scans of this layout and mount cannot be merged (``None`` when they can): no beam, a NaN, infinite or
    zero angle increment, a non-finite start angle, mount or range limits, or ``range_max <= range_min``. The
    one scanner rule: sync treats such a scanner's scans as missing and the chair falls back on them."""
    numbers = (g.angle_min, g.angle_increment, g.range_min, g.range_max, g.mount_x, g.mount_y, g.mount_yaw)
    if not all(isinstance(v, int | float) and np.isfinite(v) for v in numbers):
        return "its geometry holds a value that is not a finite number"
    if g.n_beams < 1:
        return "it has no beam"
    if g.angle_increment == 0.0:
        return "its angle increment is 0"
    if not 0.0 <= g.range_min < g.range_max:
        return f"its range limits are impossible (range_min {g.range_min}, range_max {g.range_max})"
    return None


def has_reading(ranges: AnyFloat, g: ScannerGeometry) -> npt.NDArray[np.bool_]:
    """Per scan (rows of ``ranges``, or one scan), whether it holds any real reading: a return within
    ``[range_min, range_max]``, or +/-Inf (REP 117: nothing in range, or too close to measure). A scan of NaNs
    or out-of-range values only (a dead or blinded scanner) holds none and is missing, in sync as on the chair;
    so is every scan of a scanner whose geometry is impossible (:func:`geometry_problem`)."""
    r = np.atleast_2d(np.asarray(ranges, dtype=np.float64))
    if geometry_problem(g) is not None or r.shape[-1] == 0:
        return np.zeros(r.shape[0], dtype=bool)
    ok: npt.NDArray[np.bool_] = np.any(np.isinf(r) | (np.isfinite(r) & (r >= g.range_min) & (r <= g.range_max)),
                                       axis=-1)
    return ok


def bin_angles(beams: int = 360) -> npt.NDArray[np.float64]:
    """Centre angle (rad, base frame) of each merged bin."""
    width = 2.0 * np.pi / beams
    return -np.pi + width * (np.arange(beams, dtype=np.float64) + 0.5)


def merge_scans(
    ranges: Sequence[AnyFloat], geometry: Sequence[ScannerGeometry], beams: int = 360
) -> npt.NDArray[np.float32]:
    """Merge scans into ``(n, beams)`` ranges from the base origin (Inf where no bin has a return).

    A reading of -Inf (REP 117: an object closer than the scanner can measure) counts as ``range_min``; NaN,
    +Inf and readings outside ``[range_min, range_max]`` are no return.

    ``ranges[k]`` is an ``(n, n_beams_k)`` array (or one ``(n_beams_k,)`` scan) of scanner ``k``'s readings
    at the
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
    for given, g in zip(arrays, geometry, strict=True):
        if given.shape != (n, g.n_beams):
            raise ValueError(f"scan shape {given.shape} does not match ({n}, {g.n_beams})")
        r = np.where(given == -np.inf, g.range_min, given)  # REP 117: -Inf, an object too close to measure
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


def invert(ranges: AnyFloat) -> npt.NDArray[np.float32]:
    """The paper's cleaning: NaN -> Inf, then 1/r (Inf -> 0). Non-positive ranges count as no return."""
    r = np.asarray(ranges, dtype=np.float32)
    r = np.where(np.isnan(r) | (r <= 0), np.float32(np.inf), r)
    with np.errstate(divide="ignore"):
        return (np.float32(1.0) / r).astype(np.float32)


def reduce_directions(inverted: AnyFloat, directions: int) -> npt.NDArray[np.float32]:
    """Pool an inverted scan ``(..., beams)`` into ``directions`` equal sectors, keeping each sector's nearest
    return (the largest inverted reading); ``beams`` must be a multiple of ``directions``."""
    a = np.asarray(inverted, dtype=np.float32)
    beams = a.shape[-1]
    if directions <= 0 or beams % directions:
        raise ValueError(f"{beams} beams cannot be pooled into {directions} equal directions")
    pooled: npt.NDArray[np.float32] = a.reshape(*a.shape[:-1], directions, beams // directions).max(axis=-1)
    return pooled


@dataclass(frozen=True)
class FeatureSpec:
    """The ordered feature vector: ``n_scan`` scan features first (``scan_000`` ...), then named scalars.

    ``beams`` is the merged scan's width; ``directions`` (optional) pools it into fewer sectors.
    ``scalars`` are
    column names of the synced table (``gaze_yaw``, ``user_lin``, ...), in order. Stored as a dict in the
    dataset's
    ``info.json`` and the model artifact's manifest, so both ends build the very same vector.
    """

    beams: int = 360
    directions: int | None = None
    scan: bool = True
    scalars: tuple[str, ...] = ()

    @classmethod
    def from_features(
        cls, features: Sequence[str], beams: int = 360, directions: int | None = None
    ) -> FeatureSpec:
        """From a protocol's ``features`` list (``scan`` anywhere in it: the scan block, placed first)."""
        return cls(beams=beams, directions=directions, scan="scan" in features,
                   scalars=tuple(f for f in features if f != "scan"))

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> FeatureSpec:
        directions = doc.get("directions")
        return cls(beams=int(doc.get("beams", 360)),
                   directions=None if directions is None else int(directions),
                   scan=bool(doc.get("scan", True)), scalars=tuple(str(s) for s in doc.get("scalars", ())))

    def to_dict(self) -> dict[str, Any]:
        return {"beams": self.beams, "directions": self.directions, "scan": self.scan,
                "scalars": list(self.scalars), "names": list(self.names)}

    @property
    def n_scan(self) -> int:
        if not self.scan:
            return 0
        return self.beams if self.directions is None else self.directions

    @property
    def names(self) -> tuple[str, ...]:
        width = max(3, len(str(self.n_scan - 1)))
        return (*(f"scan_{i:0{width}d}" for i in range(self.n_scan)), *self.scalars)


def feature_matrix(
    inverted_scan: AnyFloat | None, scalars: Mapping[str, AnyFloat | float], spec: FeatureSpec
) -> npt.NDArray[np.float64]:
    """Assemble ``(n, d)`` features from inverted merged scans ``(n, beams)`` and scalar columns ``(n,)``."""
    parts: list[npt.NDArray[np.float64]] = []
    n: int | None = None
    if spec.scan:
        if inverted_scan is None:
            raise ValueError("the feature spec needs a scan")
        scan = np.atleast_2d(np.asarray(inverted_scan, dtype=np.float32))
        if scan.shape[-1] != spec.beams:
            raise ValueError(f"scan has {scan.shape[-1]} beams, the feature spec expects {spec.beams}")
        if spec.directions is not None:
            scan = reduce_directions(scan, spec.directions)
        parts.append(scan.astype(np.float64))
        n = scan.shape[0]
    for name in spec.scalars:
        if name not in scalars:
            raise ValueError(f"feature {name!r} missing (have {sorted(scalars)})")
        col = np.atleast_1d(np.asarray(scalars[name], dtype=np.float64))
        if n is None:
            n = col.shape[0]
        if col.shape != (n,):
            raise ValueError(f"feature {name!r} has shape {col.shape}, expected ({n},)")
        parts.append(col[:, None])
    if not parts:
        raise ValueError("the feature spec is empty")
    return np.concatenate(parts, axis=1)


def feature_vector(
    inverted_scan: AnyFloat | None, scalars: Mapping[str, float], spec: FeatureSpec
) -> npt.NDArray[np.float64]:
    """One tick's ``(d,)`` features: the inverted merged scan ``(beams,)``, then the scalars, per ``spec``."""
    scan = None if inverted_scan is None else np.asarray(inverted_scan, dtype=np.float32).reshape(1, -1)
    values = {k: np.float64(v) for k, v in scalars.items()}
    row: npt.NDArray[np.float64] = feature_matrix(scan, values, spec)[0]
    return row
