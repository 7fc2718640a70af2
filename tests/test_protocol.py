"""Protocols are data: the shipped ones load, bad ones fail with one clear line naming the file."""

from __future__ import annotations

from pathlib import Path

import pytest

from ladpipe.errors import ProtocolError
from ladpipe.protocol import PIPELINES_DIR, load_protocol


def test_generalisation_protocol_loads_by_name() -> None:
    p = load_protocol("generalisation-2019")
    assert p.rate_hz == 4.0
    assert p.period_ns == 250_000_000
    assert p.features == ("scan", "gaze_yaw", "user_lin", "user_ang")
    assert p.target == ("assist_ang",)
    assert len(p.scan_topics) == 3
    assert p.split.train == ("A", "B") and p.split.test == ("C",)
    assert "help" in p.states


@pytest.mark.parametrize("path", sorted(PIPELINES_DIR.glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_protocol_loads(path: Path) -> None:
    assert load_protocol(path).name == path.stem


def test_unparseable_protocol(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ProtocolError, match=r"bad\.yaml: does not parse"):
        load_protocol(bad)


def test_protocol_problems_are_collected(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "name: x\nrate_hz: -1\ntopics: {scans: [], wheels: /w}\nfeatures: [scan, colour]\ntarget: []\n"
    )
    with pytest.raises(ProtocolError) as exc:
        load_protocol(bad)
    msg = str(exc.value)
    for part in ("rate_hz", "wheels", "colour", "topics.scans", "target"):
        assert part in msg


def test_unknown_protocol_name_lists_known() -> None:
    with pytest.raises(ProtocolError, match="generalisation-2019"):
        load_protocol("no-such-protocol")


def test_alignment_and_the_2016_variants() -> None:
    assert load_protocol("generalisation-2019").alignment.auto
    aligned, literal = load_protocol("one-shot-2016"), load_protocol("one-shot-2016-literal")
    assert aligned.alignment.auto and aligned.target_derived == ("joint_cmd",)
    assert literal.alignment.delay_ms == 0.0 and literal.target_derived == ("joint_cmd",)
    assert literal.features == aligned.features and literal.target == aligned.target


def test_bad_alignment_and_ages_are_one_error(tmp_path: Path) -> None:
    import yaml

    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["alignment"] = {"delay_ms": -5, "every": 3}
    doc["max_age_ms"]["gaze"] = "soon"
    doc["tolerance_ms"] = {"scans": 100}
    doc["target_derived"] = ["cmd"]
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    msg = str(err.value)
    parts = ("alignment.delay_ms", "unknown 'alignment' keys ['every']", "max_age_ms.gaze", "tolerance_ms", "'cmd'")
    for part in parts:
        assert part in msg, part


def _with(tmp_path: Path, drop: tuple[str, ...] = (), **changes: object) -> Path:
    import yaml

    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc.update(changes)
    for key in drop:
        del doc[key]
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_every_key_sync_reads_is_a_validated_attribute(tmp_path: Path) -> None:
    shipped = load_protocol("generalisation-2019")
    assert shipped.remote_clock == ("assist_cmd",) and shipped.demonstrator_roles == ("assist_cmd",)
    mine = load_protocol(_with(tmp_path, remote_clock="assist_cmd", demonstrator_roles="joint_cmd"))
    assert mine.remote_clock == ("assist_cmd",) and mine.demonstrator_roles == ("joint_cmd",)
    # not given: sync judges each stream by its stamps
    assert load_protocol(_with(tmp_path, drop=("remote_clock",))).remote_clock is None


@pytest.mark.parametrize(("changes", "expected"), [
    ({"demonstrator_roles": 5}, "'demonstrator_roles' must be a list of names, got 5"),
    ({"demonstrator_roles": ["assist"]}, "'demonstrator_roles' names unknown role 'assist'"),
    ({"demonstrator_roles": []}, "'demonstrator_roles' must name at least one role"),
    ({"remote_clock": [["assist_cmd"]]}, "'remote_clock' must be a list of names"),
    ({"remote_clok": ["assist_cmd"]}, "unknown keys ['remote_clok']"),
])
def test_a_bad_key_is_one_line(tmp_path: Path, changes: dict[str, object], expected: str) -> None:
    path = _with(tmp_path, **changes)
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    line = str(err.value)
    assert line.startswith(f"{path}: ") and expected in line and "\n" not in line, line


def test_the_split_assigns_each_session() -> None:
    courses = load_protocol("generalisation-2019").split
    assert courses.assign({"course": "A", "role": "train"}) == ("train", "course A -> train")
    assert courses.assign({"course": "C", "role": "test"})[0] == "test"
    assert courses.assign({"course": "A", "role": "practice"}) == (None, "role 'practice' excluded by the protocol")
    assert courses.assign({"course": "Z", "role": "train"}) == (None, "course 'Z' is in no split")
    laps = load_protocol("one-shot-2016").split
    assert laps.train_laps and laps.test_laps
    assert laps.assign({"lap": laps.train_laps[0], "role": "train"})[0] == "train"
    assert laps.assign({"lap": laps.test_laps[0], "role": "train"})[0] == "test"
    assert laps.assign({"role": "train"})[0] is None
