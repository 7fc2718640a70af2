"""Resampling semantics: nearest within tolerance, nearest-previous for states, grid edges; exact and
properties."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ladpipe.sync.resample import live_window, make_grid, nearest, order_stream, previous


def _stream(t: list[int], v: list[float]) -> pl.DataFrame:
    return pl.DataFrame({"t_ns": pl.Series(t, dtype=pl.Int64), "v": pl.Series(v, dtype=pl.Float64)})


def test_nearest_picks_closest_within_tolerance_exactly() -> None:
    grid = make_grid(100, 400, 100)
    out = nearest(grid, _stream([90, 180, 205, 470], [1.0, 2.0, 3.0, 4.0]), "v", 30)
    assert out["t_ns"].to_list() == [100, 200, 300, 400]
    assert out["v"].to_list() == [1.0, 3.0, None, None]
    assert out["age_v_ns"].to_list() == [10, -5, None, None]


def test_nearest_tolerance_is_inclusive() -> None:
    out = nearest(make_grid(100, 100, 100), _stream([130], [7.0]), "v", 30)
    assert out["v"].to_list() == [7.0]
    out = nearest(make_grid(100, 100, 100), _stream([131], [7.0]), "v", 30)
    assert out["v"].to_list() == [None]


def test_previous_never_takes_a_later_sample() -> None:
    grid = make_grid(100, 500, 100)
    out = previous(grid, _stream([101, 150, 199, 420], [1.0, 2.0, 3.0, 4.0]), "v", 150)
    # 100: nothing at or before; 200: 199; 300: 199 (101 ns old); 400: 199 is 201 old -> none; 500: 420
    assert out["v"].to_list() == [None, 3.0, 3.0, None, 4.0]
    assert out["age_v_ns"].to_list() == [None, 1, 101, None, 80]


def test_previous_accepts_a_sample_exactly_at_the_tick() -> None:
    out = previous(make_grid(200, 200, 100), _stream([200, 300], [1.0, 2.0]), "v", 10)
    assert out["v"].to_list() == [1.0]
    assert out["age_v_ns"].to_list() == [0]


def test_grid_edges_are_inside_the_live_window() -> None:
    a, b = _stream([105, 300, 990], [0, 0, 0]), _stream([50, 700, 901], [0, 0, 0])
    window = live_window([a, b])
    assert window == (105, 901)
    grid = make_grid(*window, 100)
    assert grid["t_ns"].to_list() == [200, 300, 400, 500, 600, 700, 800, 900]
    assert make_grid(200, 200, 100)["t_ns"].to_list() == [200]
    assert make_grid(201, 299, 100).height == 0
    assert live_window([_stream([0, 10], [0, 0]), _stream([20, 30], [0, 0])]) is None


def test_order_stream_sorts_and_breaks_ties_by_value() -> None:
    s = order_stream(_stream([30, 10, 10], [1.0, 5.0, 2.0]))
    assert s["t_ns"].to_list() == [10, 10, 30]
    assert s["v"].to_list() == [2.0, 5.0, 1.0]


times = st.lists(st.integers(min_value=0, max_value=10_000), min_size=1, max_size=60)


@settings(max_examples=60, deadline=None)
@given(times, st.integers(min_value=1, max_value=400), st.integers(min_value=10, max_value=500))
def test_nearest_is_never_beyond_tolerance_and_is_the_nearest(t: list[int], tol: int, period: int) -> None:
    stream = _stream(t, [float(x) for x in t])
    grid = make_grid(0, 10_000, period)
    out = nearest(grid, stream, "v", tol)
    ticks = out["t_ns"].to_numpy()
    arr = np.asarray(t)
    best = np.abs(ticks[:, None] - arr[None, :]).min(axis=1)
    age = out["age_v_ns"].to_numpy(allow_copy=True)
    got = out["age_v_ns"].is_not_null().to_numpy()
    assert np.all(got == (best <= tol))
    assert np.all(np.abs(age[got]) <= tol)
    assert np.all(np.abs(age[got]) == best[got])
    assert np.all(out["v"].to_numpy()[got] == ticks[got] - age[got])  # the value belongs to the chosen sample


@settings(max_examples=60, deadline=None)
@given(times, st.integers(min_value=1, max_value=2000), st.integers(min_value=10, max_value=500))
def test_previous_is_never_from_the_future(t: list[int], tol: int, period: int) -> None:
    out = previous(make_grid(0, 10_000, period), _stream(t, [float(x) for x in t]), "v", tol)
    ticks = out["t_ns"].to_numpy()
    arr = np.asarray(t)
    got = out["age_v_ns"].is_not_null().to_numpy()
    age = out["age_v_ns"].to_numpy(allow_copy=True)
    assert np.all(age[got] >= 0)
    assert np.all(age[got] <= tol)
    for tick, ok, a in zip(ticks, got, age, strict=True):
        earlier = arr[arr <= tick]
        latest = earlier.max() if earlier.size else None
        if ok:
            assert tick - a == latest
        else:
            assert latest is None or tick - latest > tol


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 3000), st.integers(-5, 5)), min_size=1, max_size=50), st.integers(0, 99)
)
def test_shuffling_input_rows_changes_nothing(rows: list[tuple[int, int]], seed: int) -> None:
    stream = pl.DataFrame(
        {"t_ns": [r[0] for r in rows], "v": [float(r[1]) for r in rows]},
        schema={"t_ns": pl.Int64, "v": pl.Float64},
    )
    shuffled = stream.sample(fraction=1.0, shuffle=True, seed=seed)
    grid = make_grid(0, 3000, 70)
    for fn in (nearest, previous):
        assert fn(grid, stream, "v", 120).equals(fn(grid, shuffled, "v", 120))


@settings(max_examples=100, deadline=None)
@given(st.integers(-(10**12), 10**12), st.integers(0, 10**10), st.integers(10**5, 10**9))
def test_grid_is_strictly_increasing_at_the_rate(start: int, span: int, period: int) -> None:
    grid = make_grid(start, start + span, period)["t_ns"].to_numpy()
    if grid.size:
        assert grid[0] >= start and grid[-1] <= start + span
        assert grid[0] - start < period and start + span - grid[-1] < period
        assert grid[0] % period == 0
    assert np.all(np.diff(grid) == period)
    assert grid.size == (start + span) // period - (-(-start // period)) + 1


def test_strict_order_check_sees_a_tie_at_every_position_and_chunk_edge(monkeypatch: pytest.MonkeyPatch) -> None:
    from ladpipe.sync import resample

    for chunk in (1, 2, 3, 7, 1 << 16):
        monkeypatch.setattr(resample, "_CHUNK", chunk)
        base = np.arange(0, 200, 10, dtype=np.int64)
        assert resample._strictly_increasing(base)
        assert resample._strictly_increasing(base[:1]) and resample._strictly_increasing(base[:0])
        for k in range(1, base.size):
            tied = base.copy()
            tied[k] = tied[k - 1]
            assert not resample._strictly_increasing(tied), (chunk, k)
            back = base.copy()
            back[k] = back[k - 1] - 1
            assert not resample._strictly_increasing(back), (chunk, k)


def test_a_chosen_tie_in_a_sorted_stream_is_broken_by_value() -> None:
    grid = make_grid(100, 300, 100)
    a = _stream([100, 200, 200, 300], [1.0, 5.0, 2.0, 3.0])
    b = _stream([100, 200, 200, 300], [1.0, 2.0, 5.0, 3.0])
    for fn in (nearest, previous):
        out_a, out_b = fn(grid, a, "v", 10), fn(grid, b, "v", 10)
        assert out_a.equals(out_b)
        assert out_a["v"][1] in (2.0, 5.0) and out_a["age_v_ns"].to_list() == [0, 0, 0]


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 600), st.integers(-3, 3)), min_size=1, max_size=60), st.integers(0, 99)
)
def test_reordering_ties_within_a_sorted_stream_changes_nothing(rows: list[tuple[int, int]], seed: int) -> None:
    """Both inputs are sorted by time (the fast path), differing only in the order of rows with equal times."""
    rng = np.random.default_rng(seed)
    ordered = sorted(rows, key=lambda r: r[0])
    jiggled = sorted(rows, key=lambda r: (r[0], rng.random()))

    def frame(rs: list[tuple[int, int]]) -> pl.DataFrame:
        return pl.DataFrame(
            {"t_ns": [r[0] for r in rs], "v": [float(r[1]) for r in rs]},
            schema={"t_ns": pl.Int64, "v": pl.Float64},
        )

    grid = make_grid(0, 600, 30)
    shuffled = frame(rows).sample(fraction=1.0, shuffle=True, seed=seed)
    for fn in (nearest, previous):
        want = fn(grid, frame(ordered), "v", 40)
        assert want.equals(fn(grid, frame(jiggled), "v", 40))
        assert want.equals(fn(grid, shuffled, "v", 40))
