"""Tiny hand-made Datasets for the learning tests: two training courses and a test course, y a known function
of X plus noise."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import F64
from ladpipe.dataset.model import Dataset


def make_dataset(n_per_session: int = 120, n_scan: int = 12, seed: int = 0,
                 fn: Callable[[F64], F64] | None = None, noise: float = 0.05) -> Dataset:
    """Two training courses (A, B) and a test course C with two tracks; y = fn(X) + noise."""
    rng = np.random.default_rng(seed)
    sessions = [("train-A", "A", "train", ""), ("train-B", "B", "train", ""),
                ("test-C-track1", "C", "test", "track1"), ("test-C-track2", "C", "test", "track2")]
    parts: dict[str, list[npt.NDArray[object]]] = {k: [] for k in
                                                   ("X", "split", "session", "course", "track", "t_ns")}
    for sid, course, split, track in sessions:
        phase = rng.uniform(0, 2 * np.pi)
        t = np.arange(n_per_session)
        angles = np.linspace(0, 2 * np.pi, n_scan, endpoint=False)
        wave = np.sin(angles[None, :] + phase + 0.05 * t[:, None])
        scan = 1.0 + 0.5 * wave + 0.05 * rng.normal(size=(t.size, n_scan))
        scalars = rng.normal(size=(t.size, 2))
        parts["X"].append(np.hstack([scan, scalars]))
        parts["split"].append(np.full(t.size, split))
        parts["session"].append(np.full(t.size, sid))
        parts["course"].append(np.full(t.size, course))
        parts["track"].append(np.full(t.size, track))
        parts["t_ns"].append((t * 250_000_000).astype(np.int64))
    X = np.vstack(parts["X"]).astype(np.float64)
    f = fn or (lambda Z: np.sin(2.0 * Z[:, 0]) + 0.5 * Z[:, -1] - 0.3 * Z[:, n_scan // 2])
    y = f(X) + noise * rng.normal(size=X.shape[0])
    n = X.shape[0]
    help_ = rng.random(n) < 0.2
    return Dataset(
        X=X, y=y.reshape(-1, 1), weight=np.where(help_, 2.0, 1.0), split=np.concatenate(parts["split"]),
        session=np.concatenate(parts["session"]), course=np.concatenate(parts["course"]),
        track=np.concatenate(parts["track"]), lap=np.full(n, -1, dtype=np.int64),
        t_ns=np.concatenate(parts["t_ns"]), help=help_,
        feature_names=(*(f"scan_{i:03d}" for i in range(n_scan)), "gaze_yaw", "user_ang"),
        target_names=("assist_ang",), n_scan=n_scan, info={"rate_hz": 4.0, "noise_floor": {"rmse_test": noise}},
    )
