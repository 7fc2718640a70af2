"""Hokuyo-like laser scanners on the chair: beam layout, self-occlusion mask, and batched ray casting.

All three scanners are cast in one numpy call (2046 rays against the course edges near the chair). A beam
whose
ray runs more than ``SELF_HIT`` metres inside the chair's footprint before leaving it hits the chair's own
body;
the driver publishes NaN there, as real drivers with a footprint filter do. Returns beyond ``range_max`` (and
random specular dropouts) read Inf.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ladpipe.arrays import F32, F64
from ladpipe.runtime.features import ScannerGeometry
from ladpipe.sim.config import ChairConfig, ScannerConfig
from ladpipe.sim.course import Course

__all__ = ["SELF_HIT", "ScannerArray"]

#: A ray that travels further than this (m) inside the footprint hits the chair itself -> NaN.
SELF_HIT = 0.10


@dataclass(frozen=True)
class _Mount:
    name: str
    x: float
    y: float
    yaw: float


class ScannerArray:
    """The chair's scanners; :meth:`scan` returns one ``(n_scanners, n_beams)`` float32 reading at a pose."""

    def __init__(self, cfg: ScannerConfig, chair: ChairConfig) -> None:
        self.cfg = cfg
        self.chair = chair
        self.mounts = [_Mount(n, x, y, yaw) for n, x, y, yaw in cfg.mounts]
        inc = np.deg2rad(cfg.increment_deg)
        self.angle_min = -inc * (cfg.n_beams - 1) / 2.0
        self.angle_increment = inc
        self.beam_angles = self.angle_min + inc * np.arange(cfg.n_beams)
        local = np.concatenate([m.yaw + self.beam_angles for m in self.mounts])
        self.local_angles = local
        self.local_x = np.repeat([m.x for m in self.mounts], cfg.n_beams)
        self.local_y = np.repeat([m.y for m in self.mounts], cfg.n_beams)
        self.self_mask = (self._exit_distance() > SELF_HIT).reshape(len(self.mounts), cfg.n_beams)

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.mounts]

    def geometries(self) -> list[ScannerGeometry]:
        """The scanners as :class:`ladpipe.runtime.features.ScannerGeometry` (for ``merge_scans``)."""
        return [
            ScannerGeometry(
                angle_min=float(self.angle_min),
                angle_increment=float(self.angle_increment),
                n_beams=self.cfg.n_beams,
                range_min=self.cfg.range_min,
                range_max=self.cfg.range_max,
                mount_x=m.x,
                mount_y=m.y,
                mount_yaw=m.yaw,
            )
            for m in self.mounts
        ]

    def _exit_distance(self) -> F64:
        """Distance from each mount along each beam to where the ray leaves the footprint rectangle."""
        c, s = np.cos(self.local_angles), np.sin(self.local_angles)
        ch = self.chair
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(c > 0, (ch.front - self.local_x) / c, (ch.back - self.local_x) / c)
            ty = np.where(s > 0, (ch.half_width - self.local_y) / s, (-ch.half_width - self.local_y) / s)
        tx = np.where(np.isfinite(tx) & (tx >= 0), tx, np.inf)
        ty = np.where(np.isfinite(ty) & (ty >= 0), ty, np.inf)
        return np.asarray(np.minimum(tx, ty), dtype=np.float64)

    def true_ranges(self, course: Course, x: float, y: float, yaw: float) -> F64:
        """Noise-free ranges ``(n_scanners, n_beams)`` from each mount at the chair pose (Inf: no edge)."""
        c, s = np.cos(yaw), np.sin(yaw)
        mx = np.array([m.x for m in self.mounts])
        my = np.array([m.y for m in self.mounts])
        start = np.array([m.yaw for m in self.mounts]) + yaw + self.angle_min
        seg = course.segments_near(x, y, self.cfg.range_max + 0.7)
        return course.cast_fans(
            x + c * mx - s * my,
            y + s * mx + c * my,
            start,
            float(self.angle_increment),
            self.cfg.n_beams,
            segments=seg,
        )

    def scan(self, course: Course, x: float, y: float, yaw: float, rng: np.random.Generator) -> F32:
        """One noisy reading of every scanner as published (float32; NaN: own body, Inf: no return)."""
        cfg = self.cfg
        d = self.true_ranges(course, x, y, yaw)
        d = d + rng.normal(0.0, cfg.range_std, d.shape)
        d = np.round(d / cfg.resolution) * cfg.resolution
        d = np.where(d > cfg.range_max, np.inf, np.maximum(d, cfg.range_min))
        d = np.where(rng.random(d.shape) < cfg.dropout_prob, np.inf, d)
        d = np.where(self.self_mask, np.nan, d)
        return d.astype(np.float32)
