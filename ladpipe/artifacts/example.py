"""A synthetic but realistic policy problem, for tests, benchmarks and docs: scans merged and inverted by the
shared feature code from three simulated scanners, plus gaze and joystick, and a smooth target."""

from __future__ import annotations

from typing import Any

import numpy as np

from ladpipe.runtime.features import FeatureSpec, ScannerGeometry, invert, merge_scans

__all__ = ["example_meta", "example_problem", "example_scanners"]


def example_scanners() -> list[ScannerGeometry]:
    """Three Hokuyo-like scanners on the chair's corners (the simulator's layout)."""
    inc = float(np.deg2rad(0.352))
    mounts = ((0.50, 0.29, 0.7854), (0.50, -0.29, -0.7854), (-0.42, 0.0, float(np.pi)))
    return [
        ScannerGeometry(
            angle_min=-inc * 341,
            angle_increment=inc,
            n_beams=682,
            range_min=0.02,
            range_max=5.6,
            mount_x=x,
            mount_y=y,
            mount_yaw=yaw,
        )
        for x, y, yaw in mounts
    ]


def example_problem(n: int, seed: int = 0) -> dict[str, Any]:
    """``n`` samples: raw ranges per scanner, gaze, joystick, the feature matrix and the target ``(n, 1)``."""
    rng = np.random.default_rng(seed)
    geoms = example_scanners()
    # A corridor of random width and heading plus noise; beyond range reads Inf, like the real driver.
    width = rng.uniform(0.8, 2.5, size=(n, 1))
    heading = rng.uniform(-0.6, 0.6, size=(n, 1))
    ranges = []
    for g in geoms:
        theta = g.mount_yaw + g.beam_angles()[None, :] - heading
        dist = np.abs(width / np.maximum(np.abs(np.sin(theta)), 1e-3)) + rng.normal(
            0, 0.01, size=(n, g.n_beams)
        )
        ranges.append(np.where(dist > g.range_max, np.inf, dist))
    merged = merge_scans(ranges, geoms)
    scan = invert(merged).astype(np.float64)
    gaze = rng.uniform(-0.8, 0.8, size=n)
    user_lin = rng.uniform(0.0, 0.6, size=n)
    user_ang = rng.uniform(-0.5, 0.5, size=n)
    X = np.hstack([scan, gaze[:, None], user_lin[:, None], user_ang[:, None]])
    y = (
        0.6 * np.tanh(heading[:, 0] * 2 + 0.3 * gaze)
        + 0.2 * user_ang
        + 0.1 * (scan[:, 150:210].max(1) - scan[:, 150:210].mean(1))
        + rng.normal(0, 0.02, size=n)
    )
    return {
        "ranges": ranges,
        "geometry": geoms,
        "gaze": gaze,
        "user_lin": user_lin,
        "user_ang": user_ang,
        "X": X,
        "y": y[:, None],
    }


def example_meta(
    reducer: str = "FullScan",
    model: str = "LR",
    n_train: int = 100,
    limits: tuple[float, float] = (-1.0, 1.0),
    max_std_share: float | None = None,
) -> dict[str, Any]:
    """Manifest fields for :func:`example_problem`'s policy under the 2019 protocol (``max_std_share``: the
    uncertainty fallback's limit, none by default)."""
    from ladpipe.artifacts.train import policy_meta
    from ladpipe.protocol import load_protocol

    protocol = load_protocol("generalisation-2019")
    spec = FeatureSpec.from_features(protocol.features, beams=protocol.scan_beams)
    scanners = [
        {"topic": t, "frame_id": f"scanner_{t.removeprefix('/scan_')}", **vars(g)}
        for t, g in zip(protocol.scan_topics, example_scanners(), strict=True)
    ]
    return policy_meta(
        name="assist-policy",
        version="0.1.0",
        protocol=protocol,
        spec=spec,
        scanners=scanners,
        limits={"assist_ang": [float(limits[0]), float(limits[1])]},
        reducer={"name": reducer, "params": {}},
        model={"name": model, "params": {}},
        dataset={"hash": None, "n_train": n_train},
        split={"key": "course", "train": ["A", "B"], "test": ["C"]},
        metrics={"per_course": {}},
        max_std_share=max_std_share,
        source_time="2019-01-01T00:00:00Z",
    )
