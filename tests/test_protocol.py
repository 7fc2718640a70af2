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
