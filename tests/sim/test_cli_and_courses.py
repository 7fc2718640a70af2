"""Bad arguments give one line and exit 1; courses are sound data; the fast ray cast is exact."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ladpipe.cli import main
from ladpipe.sim import SimConfig, course_names, load_course
from ladpipe.sim.planner import Planner
from ladpipe.sim.scanner import ScannerArray

CFG = SimConfig()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--format", "rosbag3"], "unknown log format"),
        (["--minutes", "-1"], "--minutes must be a positive"),
        (["--minutes", "0"], "--minutes must be a positive"),
        (["--protocol", "one-shot-2016", "--policy", "."], "manifest.json is missing"),
        (["--repeats", "0"], "--repeats must be"),
        (["--noise", "-0.1"], "--noise must be"),
        (["--delay-swing", "-0.1"], "--delay-swing must be"),
        (["--delay-swing", "0.3"], "must be below the mean reaction delay (0.25 s)"),
        (["--jobs", "0"], "--jobs must be a positive whole number"),
    ],
)
def test_bad_arguments_one_line_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needle: str
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(tmp_path / "out"), *args])
    assert exc.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0]


def test_unwritable_folder_one_line_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(blocker / "out")])
    assert exc.value.code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write to the output folder" in err[0] and str(blocker) in err[0]


def test_three_different_courses_with_reachable_goals() -> None:
    assert course_names() == ["A", "B", "C", "lab"]
    segs = {n: load_course(n).segments.shape[0] for n in course_names()}
    assert len(set(segs.values())) == 4
    c = load_course("C")
    assert sorted(c.tracks) == ["track1", "track2"]
    assert all(len(t) == 10 and set(t) <= set(c.goals) for t in c.tracks.values())
    for name in course_names():
        course = load_course(name)
        planner = Planner(course, CFG.chair, CFG.driver)
        for g in course.goals:
            assert np.isfinite(planner.path_cost(g, *course.start[:2])), (name, g)
            assert not course.inside([course.goals[g]]).any()


def test_scanner_fast_cast_equals_brute_force() -> None:
    sc = ScannerArray(CFG.scanner, CFG.chair)
    rng = np.random.default_rng(3)
    ch = CFG.chair
    checked = 0
    for name in course_names():
        course = load_course(name)
        while checked < 40:
            x, y = rng.uniform(0.5, 8.0, 2)
            yaw = float(rng.uniform(-np.pi, np.pi))
            if course.footprint_collides(x, y, yaw, ch.front, ch.back, ch.half_width):
                continue
            fast = sc.true_ranges(course, x, y, yaw)
            ox = x + np.cos(yaw) * sc.local_x - np.sin(yaw) * sc.local_y
            oy = y + np.sin(yaw) * sc.local_x + np.cos(yaw) * sc.local_y
            slow = course.ray_cast(ox, oy, sc.local_angles + yaw).reshape(fast.shape)
            inside = slow <= CFG.scanner.range_max  # the fast path culls edges beyond the range
            np.testing.assert_allclose(fast[inside], slow[inside])
            checked += 1
        checked = 0


def test_ray_cast_hits_a_known_wall() -> None:
    a = load_course("A")
    d = a.ray_cast(1.0, 4.5, np.array([np.pi, 0.0]))
    assert d[0] == pytest.approx(1.0)
    assert d[1] == pytest.approx(11.0)  # nothing between x = 1 and the east wall at y = 4.5
    assert a.ray_cast(3.6, 1.0, np.pi / 2) == pytest.approx(1.0)  # the box at y = 2.0 above
