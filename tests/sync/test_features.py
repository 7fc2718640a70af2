"""The shared feature transform: scanner merge geometry, inversion, and the feature vector."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ladpipe.runtime.features import (
    FeatureSpec,
    ScannerGeometry,
    bin_angles,
    feature_matrix,
    feature_vector,
    invert,
    merge_scans,
    reduce_directions,
)


def _scanner(mount: tuple[float, float, float], n: int = 5) -> ScannerGeometry:
    return ScannerGeometry(
        angle_min=-0.2,
        angle_increment=0.1,
        n_beams=n,
        range_min=0.02,
        range_max=5.6,
        mount_x=mount[0],
        mount_y=mount[1],
        mount_yaw=mount[2],
    )


def test_a_known_obstacle_lands_in_the_right_bin_at_the_right_range() -> None:
    g = _scanner((1.0, 0.0, math.pi / 2))
    ranges = np.full(5, np.inf)
    ranges[2] = 2.0  # beam angle 0 -> points along +y from (1, 0): hit at (1, 2)
    merged = merge_scans([ranges], [g], beams=360)
    expected_bin = math.floor((math.atan2(2.0, 1.0) + math.pi) / (2 * math.pi / 360))
    assert expected_bin == 243
    assert merged[expected_bin] == pytest.approx(math.sqrt(5.0), rel=1e-6)
    assert np.isinf(np.delete(merged, expected_bin)).all()
    inv = invert(merged)
    assert inv[expected_bin] == pytest.approx(1 / math.sqrt(5.0), rel=1e-6)
    assert (np.delete(inv, expected_bin) == 0).all()
    lo, hi = bin_angles(360)[expected_bin] - math.pi / 360, bin_angles(360)[expected_bin] + math.pi / 360
    assert lo <= math.atan2(2.0, 1.0) < hi


def test_two_scanners_keep_the_nearest_return_per_bin() -> None:
    a, b = _scanner((0.0, 0.0, 0.0)), _scanner((-1.0, 0.0, 0.0))
    ra, rb = np.full(5, np.inf), np.full(5, np.inf)
    ra[2], rb[2] = 3.0, 2.5  # both straight ahead: points (3, 0) and (1.5, 0)
    merged = merge_scans([ra, rb], [a, b])
    assert merged[180] == pytest.approx(1.5)


def test_readings_outside_the_valid_range_are_no_return() -> None:
    g = _scanner((0.0, 0.0, 0.0))
    merged = merge_scans([np.array([np.nan, 0.01, 6.0, np.inf, -1.0])], [g])
    assert np.isinf(merged).all()


def test_batched_merge_matches_one_by_one() -> None:
    rng = np.random.default_rng(0)
    gs = [_scanner((0.3, 0.2, 0.7), 40), _scanner((-0.3, 0.0, math.pi), 40)]
    scans = [rng.uniform(0.0, 6.0, (8, 40)), rng.uniform(0.0, 6.0, (8, 40))]
    batch = merge_scans(scans, gs)
    for i in range(8):
        np.testing.assert_array_equal(batch[i], merge_scans([s[i] for s in scans], gs))


def test_invert_nan_and_inf_become_zero_and_near_is_large() -> None:
    out = invert(np.array([np.nan, np.inf, 0.5, 2.0, 0.0, -np.inf], dtype=np.float32))
    np.testing.assert_array_equal(out, np.array([0.0, 0.0, 2.0, 0.5, 0.0, 0.0], dtype=np.float32))
    assert out.dtype == np.float32


def test_feature_vector_order_scan_first_then_scalars() -> None:
    spec = FeatureSpec.from_features(["gaze_yaw", "scan", "user_lin"], beams=8)
    assert spec.names == (
        "scan_000",
        "scan_001",
        "scan_002",
        "scan_003",
        "scan_004",
        "scan_005",
        "scan_006",
        "scan_007",
        "gaze_yaw",
        "user_lin",
    )
    scan = np.arange(8, dtype=np.float32)
    v = feature_vector(scan, {"user_lin": 0.5, "gaze_yaw": -0.25}, spec)
    np.testing.assert_array_equal(v, [0, 1, 2, 3, 4, 5, 6, 7, -0.25, 0.5])
    m = feature_matrix(
        np.stack([scan, scan]), {"user_lin": np.array([0.5, 1.0]), "gaze_yaw": np.zeros(2)}, spec
    )
    np.testing.assert_array_equal(m[1], [0, 1, 2, 3, 4, 5, 6, 7, 0.0, 1.0])
    assert FeatureSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError, match="user_lin"):
        feature_vector(scan, {"gaze_yaw": 0.0}, spec)


def test_directions_pool_each_sector_to_its_nearest_return() -> None:
    inv = np.array([[0.125, 0.75, 0.0, 0.25, 0.5, 0.0]], dtype=np.float32)
    np.testing.assert_array_equal(reduce_directions(inv, 3), [[0.75, 0.25, 0.5]])
    spec = FeatureSpec(beams=6, directions=3, scalars=("user_ang",))
    assert spec.n_scan == 3
    assert spec.names == ("scan_000", "scan_001", "scan_002", "user_ang")
    np.testing.assert_array_equal(feature_vector(inv[0], {"user_ang": 1.0}, spec), [0.75, 0.25, 0.5, 1.0])
    with pytest.raises(ValueError, match="equal directions"):
        reduce_directions(inv, 4)
