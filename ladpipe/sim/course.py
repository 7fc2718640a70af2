"""Obstacle courses as data: walls and obstacles as polygons, numbered goals, finite tracks; ground-truth
geometry.

A course file (``ladpipe/sim/courses/<name>.json``) holds ``name``, ``description``, ``bounds`` ``[x0, y0, x1,
y1]``,
``walls`` and ``obstacles`` (lists of polygons, each a list of ``[x, y]`` in metres), ``goals`` (``{"1": [x,
y]}``),
``start`` ``[x, y, yaw]`` and optional ``tracks`` (``{"track1": [goal numbers]}``). Coordinates are the course
frame,
which is also the simulator's ``odom`` frame.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
from matplotlib.path import Path as MplPath
from scipy import ndimage

from ladpipe.arrays import F64
from ladpipe.errors import UsageError
from ladpipe.io import read_json

__all__ = ["COURSES_DIR", "Course", "course_names", "load_course"]

COURSES_DIR = Path(__file__).resolve().parent / "courses"
#: Resolution (m) of the clearance grid used for fast "far from everything" checks.
CLEARANCE_CELL = 0.025


@dataclass(frozen=True, eq=False)
class Course:
    """One obstacle course with vectorised ground-truth queries."""

    name: str
    description: str
    bounds: tuple[float, float, float, float]
    polygons: tuple[F64, ...]
    goals: dict[int, tuple[float, float]]
    start: tuple[float, float, float]
    tracks: dict[str, tuple[int, ...]] = field(default_factory=dict)

    @functools.cached_property
    def segments(self) -> F64:
        """All polygon edges as an ``(S, 4)`` array of ``x0, y0, x1, y1``."""
        parts = [np.hstack([p, np.roll(p, -1, axis=0)]) for p in self.polygons]
        return np.vstack(parts)

    @functools.cached_property
    def _paths(self) -> tuple[MplPath, ...]:
        return tuple(MplPath(p) for p in self.polygons)

    def ray_cast(self, x: npt.ArrayLike, y: npt.ArrayLike, angles: npt.ArrayLike, segments: F64 | None = None) -> F64:
        """Exact distance from each origin along each world angle to the first polygon edge (Inf if none).

        ``x``, ``y`` and ``angles`` broadcast to one shape (e.g. one origin and many angles, or one origin per
        ray); ``segments`` may restrict the search to a subset of :attr:`segments`.
        """
        seg = self.segments if segments is None else segments
        ox, oy, ang = np.broadcast_arrays(
            np.asarray(x, np.float64), np.asarray(y, np.float64), np.asarray(angles, np.float64)
        )
        shape = ang.shape
        ox, oy, ang = ox.reshape(-1, 1), oy.reshape(-1, 1), ang.reshape(-1, 1)
        if seg.shape[0] == 0:
            return np.full(shape, np.inf)
        c, s = np.cos(ang), np.sin(ang)
        px, py = seg[:, 0], seg[:, 1]
        ex, ey = seg[:, 2] - px, seg[:, 3] - py
        wx, wy = px - ox, py - oy
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / (c * ey - s * ex)
            t = (wx * ey - wy * ex) * inv
            u = (s * wx - c * wy) * inv
        hit = (u >= 0.0) & (u <= 1.0) & (t > 0.0)
        return np.asarray(np.where(hit, t, np.inf).min(axis=1).reshape(shape), dtype=np.float64)

    def cast_fans(  # noqa: PLR0917 (geometry arrays read best positionally)
        self, ox: F64, oy: F64, start: F64, increment: float, n_beams: int, segments: F64 | None = None
    ) -> F64:
        """Exact ranges of ``F`` scanner fans: fan ``f`` has ``n_beams`` rays from ``(ox[f], oy[f])`` at world
        angles
        ``start[f] + i * increment`` (``increment * n_beams < 2 pi``). Returns ``(F, n_beams)``, Inf where no
        edge.

        Fast path of :meth:`ray_cast` for scanners: only edges facing the origin are kept (polygons are closed
        and
        oriented counter-clockwise), and each edge is tested only against the beams inside its angular span.
        """
        seg = self.segments if segments is None else segments
        ox, oy, start = (np.asarray(v, np.float64).ravel() for v in (ox, oy, start))
        n_fans = ox.shape[0]
        out = np.full(n_fans * n_beams, np.inf)
        if seg.shape[0] == 0:
            return out.reshape(n_fans, n_beams)
        px, py, qx, qy = (seg[None, :, k] for k in range(4))
        ex, ey = qx - px, qy - py
        wx, wy = px - ox[:, None], py - oy[:, None]
        facing = (-wx * ey + wy * ex) > 0.0  # origin on the outer side of the edge
        two_pi = 2.0 * np.pi
        a = np.mod(np.arctan2(wy, wx) - start[:, None], two_pi)
        b = np.mod(np.arctan2(qy - oy[:, None], qx - ox[:, None]) - start[:, None], two_pi)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        wrap = (hi - lo) > np.pi
        lo, hi = np.where(wrap, hi, lo), np.where(wrap, lo + two_pi, hi)
        # Beam interval of each (fan, edge); an edge spanning the fan's start angle also covers [0, lo].
        lo, hi = (
            np.concatenate([v.ravel(), np.where(wrap, v - two_pi, fill).ravel()])
            for v, fill in ((lo, np.inf), (hi, -np.inf))
        )
        lo_i = np.floor(np.minimum(lo / increment, n_beams + 1.0))
        hi_i = np.ceil(np.maximum(hi / increment, -2.0))
        i0 = np.clip(lo_i.astype(np.int64) - 1, 0, n_beams)
        i1 = np.clip(hi_i.astype(np.int64) + 1, -1, n_beams - 1)
        counts = np.where(np.tile(facing.ravel(), 2), np.maximum(i1 - i0 + 1, 0), 0)
        total = int(counts.sum())
        if total == 0:
            return out.reshape(n_fans, n_beams)
        pair2 = np.repeat(np.arange(counts.size), counts)
        offs = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        beam = i0[pair2] + offs
        pair = pair2 % facing.size
        fan = pair // seg.shape[0]
        theta = start[fan] + beam * increment
        c, s = np.cos(theta), np.sin(theta)
        pwx, pwy = wx.ravel()[pair], wy.ravel()[pair]
        pex, pey = np.broadcast_to(ex, wx.shape).ravel()[pair], np.broadcast_to(ey, wx.shape).ravel()[pair]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / (c * pey - s * pex)
            t = (pwx * pey - pwy * pex) * inv
            u = (s * pwx - c * pwy) * inv
        hit = (u >= 0.0) & (u <= 1.0) & (t > 0.0)
        np.minimum.at(out, (fan * n_beams + beam)[hit], t[hit])
        return out.reshape(n_fans, n_beams)

    def segments_near(self, x: float, y: float, radius: float) -> F64:
        """The edges that come within ``radius`` of ``(x, y)`` (for culling before a ray cast)."""
        seg = self.segments
        px, py = seg[:, 0], seg[:, 1]
        ex, ey = seg[:, 2] - px, seg[:, 3] - py
        L2 = np.maximum(ex * ex + ey * ey, 1e-12)
        u = np.clip(((x - px) * ex + (y - py) * ey) / L2, 0.0, 1.0)
        d = np.hypot(px + u * ex - x, py + u * ey - y)
        return seg[d <= radius]

    def inside(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether each ``(x, y)`` point lies inside a wall or obstacle polygon."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        out = np.zeros(len(pts), dtype=bool)
        for path in self._paths:
            out |= path.contains_points(pts)
        return out

    @functools.cached_property
    def _clearance(self) -> tuple[F64, float, float]:
        x0, y0, x1, y1 = self.bounds
        pad = 0.5
        xs = np.arange(x0 - pad, x1 + pad, CLEARANCE_CELL) + CLEARANCE_CELL / 2
        ys = np.arange(y0 - pad, y1 + pad, CLEARANCE_CELL) + CLEARANCE_CELL / 2
        gx, gy = np.meshgrid(xs, ys)
        occ = self.inside(np.column_stack([gx.ravel(), gy.ravel()])).reshape(gx.shape)
        dist = ndimage.distance_transform_edt(~occ) * CLEARANCE_CELL
        return np.asarray(dist, dtype=np.float64), float(xs[0]), float(ys[0])

    def clearance(self, x: npt.ArrayLike, y: npt.ArrayLike) -> F64:
        """Approximate distance (m, +-2.5 cm) from points to the nearest wall or obstacle (0 inside one)."""
        grid, gx0, gy0 = self._clearance
        i = np.clip(np.rint((np.asarray(y) - gy0) / CLEARANCE_CELL).astype(np.int64), 0, grid.shape[0] - 1)
        j = np.clip(np.rint((np.asarray(x) - gx0) / CLEARANCE_CELL).astype(np.int64), 0, grid.shape[1] - 1)
        return np.asarray(grid[i, j], dtype=np.float64)

    def footprint_collides(  # noqa: PLR0917 (pose then footprint, as in the docs)
        self, x: float, y: float, yaw: float, front: float, back: float, half_width: float
    ) -> bool:
        """Exact test: does the chair's rectangle at this pose overlap any wall or obstacle?"""
        reach = float(np.hypot(max(front, -back), half_width))
        if float(self.clearance(x, y)) > reach + 2 * CLEARANCE_CELL:
            return False
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([[front, half_width], [back, half_width], [back, -half_width], [front, -half_width]])
        corners = np.column_stack([x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]])
        if self.inside(corners).any():
            return True
        seg = self.segments_near(x, y, reach + 0.05)
        if seg.shape[0] == 0:
            return False
        # Polygon vertices inside the rectangle (in the chair frame).
        vx, vy = seg[:, 0] - x, seg[:, 1] - y
        lx, ly = c * vx + s * vy, -s * vx + c * vy
        if np.any((lx > back) & (lx < front) & (np.abs(ly) < half_width)):
            return True
        # Edge crossings: each footprint edge against each course edge.
        fp = np.hstack([corners, np.roll(corners, -1, axis=0)])
        return bool(_segments_cross(fp, seg).any())

    def goal(self, number: int) -> tuple[float, float]:
        return self.goals[number]


def _ccw(poly: F64) -> F64:
    """The polygon with counter-clockwise vertex order (positive signed area)."""
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return poly if area > 0 else poly[::-1].copy()


def _segments_cross(a: F64, b: F64) -> npt.NDArray[np.bool_]:
    """``(A, B)`` matrix: does segment ``a[i]`` properly cross segment ``b[j]``?"""
    ax0, ay0, ax1, ay1 = (a[:, k, None] for k in range(4))
    bx0, by0, bx1, by1 = (b[None, :, k] for k in range(4))

    def orient(px: F64, py: F64, qx: F64, qy: F64, rx: F64, ry: F64) -> F64:  # noqa: PLR0917
        return np.asarray((qx - px) * (ry - py) - (qy - py) * (rx - px))

    d1 = orient(bx0, by0, bx1, by1, ax0, ay0)
    d2 = orient(bx0, by0, bx1, by1, ax1, ay1)
    d3 = orient(ax0, ay0, ax1, ay1, bx0, by0)
    d4 = orient(ax0, ay0, ax1, ay1, bx1, by1)
    return np.asarray((d1 * d2 < 0) & (d3 * d4 < 0))


def course_names() -> list[str]:
    """Names of the shipped courses."""
    return sorted(p.stem for p in COURSES_DIR.glob("*.json"))


@functools.lru_cache(maxsize=16)
def load_course(name: str) -> Course:
    """Load a shipped course by name (``A``, ``B``, ``C``) or a course JSON file by path."""
    path = Path(name) if name.endswith(".json") else COURSES_DIR / f"{name}.json"
    fix = "see ladpipe/sim/courses/A.json for the format"
    doc = read_json(path, fix=fix, missing_ok=True, error=UsageError)
    if doc is None:
        raise UsageError("no such course", path=path, fix=f"known courses: {', '.join(course_names())}")
    try:
        polys = tuple(_ccw(np.asarray(p, dtype=np.float64)) for p in (*doc.get("walls", []), *doc.get("obstacles", [])))
        return Course(
            name=str(doc["name"]),
            description=str(doc.get("description", "")),
            bounds=tuple(float(v) for v in doc["bounds"]),  # type: ignore[arg-type]
            polygons=polys,
            goals={int(k): (float(v[0]), float(v[1])) for k, v in doc["goals"].items()},
            start=tuple(float(v) for v in doc["start"]),  # type: ignore[arg-type]
            tracks={str(k): tuple(int(g) for g in v) for k, v in (doc.get("tracks") or {}).items()},
        )
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as err:
        raise UsageError(f"bad course file: {err}", path=path, fix=fix) from err
