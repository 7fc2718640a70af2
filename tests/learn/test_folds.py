"""Folds: contiguous blocks per session never mix train and validation; random folds partition the rows."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ladpipe.learn.folds import block_folds, leave_one_group_out, make_folds, random_folds


def _rows(sizes: list[int]) -> tuple[np.ndarray, np.ndarray]:
    session = np.concatenate([np.full(n, f"s{i}") for i, n in enumerate(sizes)])
    t = np.concatenate([np.arange(n, dtype=np.int64) * 250_000_000 for n in sizes])
    return session, t


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(30, 80), min_size=1, max_size=3), st.integers(2, 5), st.integers(0, 4))
def test_block_folds_never_share_a_block(sizes: list[int], k: int, gap: int) -> None:
    session, t = _rows(sizes)
    folds = block_folds(session, t, k=k, gap=gap)
    assert len(folds) == k
    seen = np.concatenate([val for _, val in folds])
    assert np.array_equal(np.sort(seen), np.arange(session.size))  # every row validated exactly once
    for train, val in folds:
        assert not set(train) & set(val)
        for s in np.unique(session[val]):
            v = val[session[val] == s]
            assert np.array_equal(v, np.arange(v[0], v[-1] + 1))  # one contiguous block per session
            tr = train[session[train] == s]
            if tr.size:  # the gap keeps training rows away from the block's edges
                assert np.min(np.abs(tr[:, None] - v[None, :])) > gap


def test_block_folds_follow_time_not_row_order() -> None:
    session = np.array(["a"] * 10)
    t = np.arange(10, dtype=np.int64)[::-1].copy()
    _, val = block_folds(session, t, k=2)[0]
    assert set(val) == set(range(5, 10))  # the earliest times are the last rows


def test_random_folds_partition() -> None:
    folds = random_folds(53, k=5, seed=1)
    seen = np.sort(np.concatenate([v for _, v in folds]))
    assert np.array_equal(seen, np.arange(53))
    assert not np.array_equal(folds[0][1], random_folds(53, k=5, seed=2)[0][1])


def test_make_folds_rejects_unknown_kind() -> None:
    session, t = _rows([10])
    with pytest.raises(ValueError, match="unknown fold kind"):
        make_folds("nope", session, t, k=5, gap=0, seed=0)


def test_leave_one_group_out() -> None:
    groups = np.array(["A", "A", "B", "C"])
    out = leave_one_group_out(groups)
    assert [g for g, _, _ in out] == ["A", "B", "C"]
    assert list(out[0][2]) == [0, 1] and list(out[0][1]) == [2, 3]
    assert leave_one_group_out(np.array(["A", "A"])) == []
