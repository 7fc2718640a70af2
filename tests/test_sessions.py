"""The sessions manifest round-trips and rejects bad entries with every problem named."""

from __future__ import annotations

from pathlib import Path

import pytest

from ladpipe.errors import DataError
from ladpipe.sessions import Session, no_demonstrator, read_sessions, write_sessions


def test_round_trip(tmp_path: Path) -> None:
    sessions = [
        Session(
            "train-A",
            tmp_path / "train-A.mcap",
            "A",
            1,
            "d1",
            "a1",
            "train",
            extra={"sim": {"noise_std": 0.05}},
        ),
        Session("test-C-track1", tmp_path / "t.mcap", "C", 1, "d1", "a1", "test", track="1", lap=None),
    ]
    path = tmp_path / "sessions.yaml"
    write_sessions(path, sessions)
    assert "train-A.mcap" in path.read_text()
    back = read_sessions(path)
    assert back == sessions


def test_bad_entries_collected(tmp_path: Path) -> None:
    path = tmp_path / "sessions.yaml"
    path.write_text(
        "sessions:\n- {id: a, log: a.mcap, course: A, day: 1, driver: d, demonstrator: x, role: exam}\n"
        "- {id: a, log: b.mcap}\n"
    )
    with pytest.raises(DataError) as exc:
        read_sessions(path)
    assert "exam" in str(exc.value) and "lacks" in str(exc.value) and "sessions.yaml" in str(exc.value)


@pytest.mark.parametrize("value, none", [("none", True), (" None ", True), ("-", True), ("null", True),
                                         (None, True), ("alice", False), ("", False)])
def test_no_demonstrator(value: object, none: bool) -> None:
    assert no_demonstrator({"demonstrator": value}) is none
    assert not no_demonstrator({})
