"""LeRobot's statistics as ``ladpipe.interop.lerobot_stats`` computes them: the quantiles, extremes and counts that
lerobot 0.4.4's ``compute_stats`` gives (its histogram estimate, not numpy's quantiles), its aggregation over
episodes, and float64 moments; where lerobot is installed, against lerobot itself on random inputs."""

from __future__ import annotations

import importlib
import importlib.util

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ladpipe.interop.lerobot_stats import QUANTILES, aggregate_stats, episode_stats, feature_stats, stats_json

QKEYS = ("q01", "q10", "q50", "q90", "q99")


def _episode() -> npt.NDArray[np.float32]:
    """Twenty frames of a two-dimensional float32 feature, as LeRobot's writer holds a vector."""
    k = np.arange(20)
    return np.stack([k**2 / 7, np.sin(k)], axis=1).astype(np.float32)


#: lerobot 0.4.4, ``get_feature_stats(x, axis=0, keepdims=...)`` on these very inputs (lerobot-env, numpy 2.2.6).
LEROBOT = {
    "vector": {
        "min": [0.0, -0.9999902248382568], "max": [51.57143020629883, 0.9906073808670044], "count": [20],
        "q01": [-1.000000013351432e-10, -0.9999902248382568], "q10": [0.1444000005722046, -0.9613726139068604],
        "q50": [11.57262897491455, 8.606910705566406e-05], "q90": [41.2880859375, 0.9093910455703735],
        "q99": [51.569367218017575, 0.9905277729034424],
    },
    "index": {"min": [3], "max": [9], "count": [7], "q01": [2.9999999999], "q10": [2.9999999999],
              "q50": [6.00060000000002], "q90": [8.999160000099971], "q99": [8.999916000099997]},
    "timestamp": {"min": [0.0], "max": [2.0], "count": [9], "q01": [-1e-10], "q10": [-1e-10],
                  "q50": [1.00020000000002], "q90": [1.999640000099964], "q99": [1.9999640000999963]},
    # aggregate_stats([frames 0-11, frames 12-19]): each quantile the count-weighted mean of the episodes'
    "aggregated": {
        "min": [0.0, -0.9999902248382568], "max": [51.57143020629883, 0.9906073808670044], "count": [20],
        "q01": [8.228571319520078, -0.9845531225204468], "q10": [8.314031890034675, -0.9599170327186585],
        "q50": [15.003542566299439, -0.11487364768981934], "q90": [29.199196815490723, 0.9417021656036377],
        "q99": [30.999553802490233, 0.9898167581558228],
    },
}


def _lists(stats: dict[str, npt.NDArray[np.float64]], keys: tuple[str, ...]) -> dict[str, list[float]]:
    return {k: np.asarray(stats[k]).tolist() for k in keys}


@pytest.mark.parametrize(
    ("name", "values"),
    [("vector", _episode()), ("index", np.arange(3, 10)), ("timestamp", np.arange(9) / 4)],
)
def test_extremes_counts_and_quantiles_are_lerobots(name: str, values: npt.NDArray[np.float64]) -> None:
    """Bit for bit: a float32 vector (the histogram's edges in float32, the step into a bin in float64), int64
    indices (their extremes stay integers) and float64 timestamps."""
    assert _lists(feature_stats(values), tuple(LEROBOT[name])) == LEROBOT[name]


def test_quantiles_are_the_histogram_estimate_not_numpys() -> None:
    """LeRobot's q01 of a column whose lowest bin already holds 1 % of the frames is that bin's lower edge (the
    minimum less 1e-10), and its q50 the upper edge of the median frame's bin; numpy interpolates between
    frames. The export must carry LeRobot's numbers, which a LeRobot normaliser reads."""
    got = feature_stats(_episode())
    exact = np.quantile(_episode().astype(np.float64), [0.01, 0.5], axis=0)
    assert got["q01"][0] < 0.0 < exact[0][0]
    assert abs(got["q50"][0] - exact[1][0]) > 1.0


def test_moments_are_float64() -> None:
    values = _episode()
    got = feature_stats(values)
    np.testing.assert_array_equal(got["mean"], values.astype(np.float64).mean(0))
    np.testing.assert_array_equal(got["std"], values.astype(np.float64).std(0))
    assert got["min"].dtype == np.float32 and feature_stats(np.arange(3, 10))["max"].dtype == np.int64


def test_one_frame_episode_has_its_value_as_every_quantile() -> None:
    """LeRobot's ``_compute_basic_stats``: fewer than two frames, every quantile is the mean, std 0."""
    frame = _episode()[5:6]
    got = feature_stats(frame)
    for key in QKEYS:
        np.testing.assert_array_equal(got[key], frame[0].astype(np.float64))
    np.testing.assert_array_equal(got["std"], [0.0, 0.0])
    assert got["count"].tolist() == [1]


def test_aggregate_is_lerobots() -> None:
    """Two episodes folded as ``aggregate_stats`` folds them: quantiles count-weighted (to float rounding:
    lerobot sums in another order), extremes and count exact, mean and variance those of the pooled frames."""
    values = _episode()
    first, second = episode_stats({"x": values[:12]}), episode_stats({"x": values[12:]})
    got = aggregate_stats([first, second])["x"]
    want = LEROBOT["aggregated"]
    assert _lists(got, ("min", "max", "count")) == {k: want[k] for k in ("min", "max", "count")}
    for key in QKEYS:
        np.testing.assert_allclose(got[key], want[key], rtol=1e-12)
    pooled = values.astype(np.float64)
    np.testing.assert_allclose(got["mean"], pooled.mean(0), rtol=1e-13)
    np.testing.assert_allclose(got["std"], pooled.std(0), rtol=1e-12)


def test_stats_json_is_plain_lists() -> None:
    doc = stats_json(episode_stats({"i": np.arange(4), "v": _episode()}))
    assert doc["i"]["count"] == [4] and doc["i"]["max"] == [3] and isinstance(doc["i"]["max"][0], int)
    assert set(doc["v"]) == {"min", "max", "mean", "std", "count", *QKEYS}
    assert len(QUANTILES) == len(QKEYS)


@pytest.mark.skipif(importlib.util.find_spec("lerobot") is None,
                    reason="lerobot is not installed (it needs its own environment: README, LeRobot datasets)")
@settings(max_examples=40, deadline=None)
@given(
    hnp.arrays(np.float32, st.tuples(st.integers(2, 60), st.integers(1, 3)),
               elements=st.floats(-1e3, 1e3, width=32, allow_nan=False)),
)
def test_against_lerobot(values: npt.NDArray[np.float32]) -> None:
    module = importlib.import_module("lerobot.datasets.compute_stats")
    want = module.get_feature_stats(values, axis=0, keepdims=False)
    got = feature_stats(values)
    for key in ("min", "max", "count", *QKEYS):
        np.testing.assert_array_equal(np.asarray(got[key], np.float64), np.asarray(want[key], np.float64), key)
    np.testing.assert_allclose(got["mean"], want["mean"], rtol=1e-5, atol=1e-3)
