"""The driver's sense of the way: a geodesic cost-to-goal field per goal on a grid, and path look-ahead.

The driver knows the course (as a person does), so each goal gets a Dijkstra field over the passable cells
(clearance above the chair's half width), with extra cost near walls so paths keep a comfortable margin.
``lookahead`` follows the steepest descent a few cells from the chair's cell; the driver steers at that point
and
looks at it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ladpipe.arrays import F64, I64
from ladpipe.sim.config import ChairConfig, DriverConfig
from ladpipe.sim.course import Course

__all__ = ["GoalField", "Planner"]

_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


@dataclass(frozen=True)
class GoalField:
    """Cost-to-goal per cell and the next cell along the steepest descent (flat indices)."""

    cost: F64
    nxt: I64


class Planner:
    """Grid planner for one course; goal fields are computed lazily and cached."""

    def __init__(self, course: Course, chair: ChairConfig, driver: DriverConfig) -> None:
        self.course = course
        self.cell = driver.planner_cell
        x0, y0, x1, y1 = course.bounds
        self.x0, self.y0 = x0, y0
        self.nx = int(np.ceil((x1 - x0) / self.cell))
        self.ny = int(np.ceil((y1 - y0) / self.cell))
        xs = x0 + (np.arange(self.nx) + 0.5) * self.cell
        ys = y0 + (np.arange(self.ny) + 0.5) * self.cell
        gx, gy = np.meshgrid(xs, ys)
        self.centres = np.column_stack([gx.ravel(), gy.ravel()])
        clear = course.clearance(gx, gy)
        self.passable = clear > chair.half_width + 0.07
        penalty = np.clip((driver.planner_margin - clear) / driver.planner_margin, 0.0, 1.0)
        self.cell_cost = 1.0 + driver.planner_wall_cost * penalty
        # Nearest passable cell, for a chair that ended up in a cell the planner avoids.
        _, idx = ndimage.distance_transform_edt(~self.passable, return_indices=True)
        self.snap = (idx[0] * self.nx + idx[1]).ravel().astype(np.int64)
        self._graph = self._build_graph()

    def _build_graph(self) -> coo_matrix:
        rows: list[I64] = []
        cols: list[I64] = []
        vals: list[F64] = []
        ny, nx = self.ny, self.nx
        flat = np.arange(ny * nx, dtype=np.int64).reshape(ny, nx)
        for di, dj in _NEIGHBOURS:
            a = flat[max(0, -di) : ny - max(0, di), max(0, -dj) : nx - max(0, dj)]
            b = flat[
                max(0, di) : ny - max(0, -di) if di < 0 else ny,
                max(0, dj) : nx - max(0, -dj) if dj < 0 else nx,
            ]
            a, b = a.ravel(), b.ravel()
            ok = self.passable.ravel()[a] & self.passable.ravel()[b]
            step = float(np.hypot(di, dj)) * self.cell
            w = step * 0.5 * (self.cell_cost.ravel()[a] + self.cell_cost.ravel()[b])
            rows.append(a[ok])
            cols.append(b[ok])
            vals.append(w[ok])
        n = ny * nx
        return coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))

    def cell_of(self, x: float, y: float) -> int:
        j = min(max(int((x - self.x0) / self.cell), 0), self.nx - 1)
        i = min(max(int((y - self.y0) / self.cell), 0), self.ny - 1)
        return i * self.nx + j

    @functools.lru_cache(maxsize=64)  # noqa: B019 (one planner per course and session, few goals)
    def field(self, goal: int) -> GoalField:
        gx, gy = self.course.goal(goal)
        start = int(self.snap[self.cell_of(gx, gy)])
        cost = np.asarray(dijkstra(self._graph.tocsr(), directed=False, indices=start), dtype=np.float64)
        grid = cost.reshape(self.ny, self.nx)
        padded = np.pad(grid, 1, constant_values=np.inf)
        flat = np.arange(self.ny * self.nx, dtype=np.int64).reshape(self.ny, self.nx)
        best = grid.copy()
        nxt = flat.copy()
        for di, dj in _NEIGHBOURS:
            shifted = padded[1 + di : 1 + di + self.ny, 1 + dj : 1 + dj + self.nx]
            better = shifted < best
            best = np.where(better, shifted, best)
            cand = np.clip(flat + di * self.nx + dj, 0, self.ny * self.nx - 1)
            nxt = np.where(better, cand, nxt)
        return GoalField(cost=cost, nxt=nxt.ravel())

    def lookahead(self, goal: int, x: float, y: float, steps: int) -> tuple[float, float]:
        """A point ``steps`` cells down the goal's field from ``(x, y)`` (the goal itself when that near)."""
        f = self.field(goal)
        cell = int(self.snap[self.cell_of(x, y)])
        nxt = f.nxt
        for _ in range(steps):
            n = int(nxt[cell])
            if n == cell:
                return self.course.goal(goal)
            cell = n
        cx, cy = self.centres[cell]
        return float(cx), float(cy)

    def path_cost(self, goal: int, x: float, y: float) -> float:
        return float(self.field(goal).cost[int(self.snap[self.cell_of(x, y)])])
