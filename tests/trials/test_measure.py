"""The per-trial counting rules on hand-made streams."""

from __future__ import annotations

import numpy as np

from ladpipe.trials.measure import _jerk_rms, _rising_edges


def test_rising_edges_count_presses_inside_the_trial_only() -> None:
    t = np.array([0, 10, 20, 30, 40, 50, 60, 70], dtype=np.int64)
    v = np.array([0, 1, 1, 0, 1, 0, 1, 1], dtype=bool)
    assert _rising_edges(t, v, 0, 70) == 3
    assert _rising_edges(t, v, 15, 70) == 2  # held since before the start: not a new press
    assert _rising_edges(t, v, 15, 45) == 1
    assert _rising_edges(t, v, 71, 90) == 0


def test_jerk_is_the_second_difference_of_the_sampled_command() -> None:
    period = 250_000_000
    ticks = np.arange(0, 6 * period, period, dtype=np.int64)
    t = ticks - 1_000_000  # each command 1 ms before its tick
    ang = np.array([0.0, 0.1, 0.4, 0.9, 1.6, 2.5])  # 0.1 k^2 rad/s: second difference 0.2 every tick
    assert np.isclose(_jerk_rms(t, ang, ticks, 50_000_000, period), 0.2 / 0.25**2)
    assert _jerk_rms(t, ang, ticks, 0, period) is None  # every sample too old: no figure
