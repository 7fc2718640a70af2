"""The causal sampling rule, once: latest at or before, at most max age old; batch and live agree."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ladpipe.runtime.sampling import (
    AT_TICK,
    DELAYED,
    LiveSampler,
    SamplingPlan,
    StreamPlan,
    fresh,
    latest_at_or_before,
)


def test_latest_at_or_before_exactly() -> None:
    t = np.array([101, 150, 199, 420], dtype=np.int64)
    idx, age = latest_at_or_before(t, np.array([100, 200, 300, 400, 500, 199], dtype=np.int64), 150)
    # 100: nothing yet; 200: 199; 300: 199 (101 old); 400: 199 is 201 old -> none; 500: 420; 199: exactly at
    assert idx.tolist() == [-1, 2, 2, -1, 3, 2]
    assert age.tolist() == [-1, 1, 101, -1, 80, 0]


def test_fresh_refuses_the_future_and_the_stale() -> None:
    assert fresh(100, 100, 0)
    assert fresh(100, 50, 50)
    assert not fresh(100, 49, 50)
    assert not fresh(100, 101, 1000)  # a message from after now is never usable


def test_equal_times_the_last_received_wins() -> None:
    idx, _ = latest_at_or_before(np.array([10, 20, 20, 30], dtype=np.int64), np.array([25], dtype=np.int64), 100)
    assert idx.tolist() == [2]


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(0, 2000), min_size=0, max_size=40),
    st.lists(st.integers(-100, 2200), min_size=1, max_size=30),
    st.integers(0, 500),
)
def test_matches_brute_force_and_never_looks_ahead(times: list[int], queries: list[int], max_age: int) -> None:
    t = np.sort(np.asarray(times, dtype=np.int64))
    q = np.asarray(queries, dtype=np.int64)
    idx, age = latest_at_or_before(t, q, max_age)
    for i, qi in enumerate(q):
        before = [k for k in range(t.size) if t[k] <= qi]
        want = before[-1] if before and qi - t[before[-1]] <= max_age else -1
        assert idx[i] == want
        if want >= 0:
            assert t[idx[i]] <= qi and age[i] == qi - t[idx[i]] <= max_age
            assert fresh(int(qi), int(t[idx[i]]), max_age)
        else:
            assert age[i] == -1


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, 5000), min_size=1, max_size=60), st.integers(1, 400), st.integers(50, 500))
def test_live_sampler_agrees_with_the_batch_rule(arrivals: list[int], max_age: int, period: int) -> None:
    """Feeding messages as they arrive and asking at each tick gives the sample the batch rule picks."""
    t = np.sort(np.asarray(arrivals, dtype=np.int64))
    plan = SamplingPlan(period, (StreamPlan("user_cmd", ("/u",), {"user_ang": "angular.z"}, max_age),))
    live = LiveSampler(plan)
    ticks = np.arange(0, 5200, period, dtype=np.int64)
    got: list[int] = []
    k = 0
    for tick in ticks:
        while k < t.size and t[k] <= tick:
            live.update("/u", int(t[k]), k)
            k += 1
        held = live.get("/u", int(tick))
        got.append(-1 if held is None else held[1])
    want, _ = latest_at_or_before(t, ticks, max_age)
    # equal times: the live sampler keeps the last one received, as the batch rule does
    assert got == want.tolist()


def test_plan_round_trips_and_marks_which_streams_are_delayed() -> None:
    plan = SamplingPlan(
        250_000_000,
        (
            StreamPlan("user_cmd", ("/u",), {"user_ang": "twist.angular.z | angular.z"}, 100_000_000),
            StreamPlan("assist_cmd", ("/a",), {"assist_ang": "angular.z"}, 100_000_000, when=AT_TICK),
            StreamPlan("help", ("/h",), {"help": "data"}, 1_000_000_000, when=AT_TICK, state=True),
        ),
        delay_ns=270_000_000,
    )
    assert SamplingPlan.from_dict(plan.to_dict()) == plan
    u, a, h = plan.streams
    assert (u.when, a.when, h.when) == (DELAYED, AT_TICK, AT_TICK)
    assert plan.with_delay(0) == SamplingPlan(plan.period_ns, plan.streams, 0)
    with pytest.raises(ValueError, match="when"):
        StreamPlan.from_dict({**u.to_dict(), "when": "later"})


def test_live_sampler_keeps_the_latest_and_ignores_late_arrivals() -> None:
    plan = SamplingPlan(100, (StreamPlan("gaze", ("/g",), {"gaze_yaw": "yaw"}, 50),))
    live = LiveSampler(plan)
    live.update("/g", 100, "a")
    live.update("/g", 90, "late")  # an out-of-order message never replaces a later one
    assert live.get("/g", 120) == (100, "a")
    assert live.get("/g", 151) is None  # stale
    assert live.latest("/g") == (100, "a")
    assert live.get("/other", 120) is None
