"""Field mappings in protocols: the safe expression language, its two evaluators, and a chair whose topics are
not the simulator's (a Joy joystick, a gaze direction vector, a help button on the joystick)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import polars as pl
import pyarrow as pa
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from ladpipe.errors import DataError, ProtocolError
from ladpipe.protocol import PIPELINES_DIR, Alignment, load_protocol
from ladpipe.runtime.fields import ExpressionError, parse
from ladpipe.sync import sync_all
from ladpipe.sync.fields import compile_expr
from tests.helpers.ingested import T0_NS, VEC3, SessionSpec, header, ticks, write_session, write_topic


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("1 + 2 * 3", 7.0),
        ("(1 + 2) * 3", 9.0),
        ("-2 * -3", 6.0),
        ("10 / 4 - 1", 1.5),
        ("atan2(1, 1) * 4", math.pi),
        ("hypot(3, 4)", 5.0),
        ("abs(-2.5) + min(1, 2) + max(1, 2)", 5.5),
        ("1 < 2", 1.0),
        ("2 <= 1", 0.0),
        ("1e-3 * 1000", 1.0),
    ],
)
def test_arithmetic_and_functions(text: str, want: float) -> None:
    assert parse(text).evaluate(None) == pytest.approx(want)


def test_fields_on_messages_objects_and_mappings() -> None:
    msg = SimpleNamespace(axes=[0.1, -0.5], vector=SimpleNamespace(x=1.0, y=1.0), buttons=[0, 1])
    assert parse("axes[1] * 0.6").evaluate(msg) == pytest.approx(-0.3)
    assert parse("atan2(vector.y, vector.x)").evaluate(msg) == pytest.approx(math.pi / 4)
    assert parse("buttons[1] > 0").evaluate(msg) == 1.0
    assert parse("isfinite(vector.x)").evaluate({"vector": {"x": math.inf}}) == 0.0
    assert [str(f) for f in parse("axes[0] + vector.x").fields()] == ["axes[0]", "vector.x"]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("axes[1] *", "ends early"),
        ("exec(1)", "unknown function 'exec'"),
        ("__import__('os')", "unexpected character"),
        ("atan2(1)", "takes 2 argument"),
        ("axes[1.5]", "whole number"),
        ("a b", "unexpected 'b'"),
        ("", "non-empty"),
        ("x | y", "unexpected character"),
    ],
)
def test_bad_expressions_say_what_is_wrong(text: str, match: str) -> None:
    with pytest.raises(ExpressionError, match=match):
        parse(text)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.booleans()), min_size=1, max_size=20),
    st.sampled_from(
        [
            "axes[0] * 0.8 - axes[1] / 2",
            "atan2(vector.y, vector.x)",
            "hypot(vector.x, axes[1]) + abs(axes[0])",
            "max(axes[0], vector.y) * (buttons[0] > 0)",
            "min(-axes[1], 3) <= vector.x",
        ]
    ),
)
def test_the_column_compiler_agrees_with_the_message_evaluator(
    rows: list[tuple[float, float, bool]], text: str
) -> None:
    expr = parse(text)
    frame = pl.DataFrame(
        {
            "axes": [[a, b] for a, b, _ in rows],
            "buttons": [[int(c)] for *_, c in rows],
            "vector": [{"x": a, "y": b} for a, b, _ in rows],
        }
    )
    compiled = compile_expr(expr, frame.schema)
    assert compiled is not None
    got = frame.select(compiled).to_series().to_numpy()
    want = [
        expr.evaluate(SimpleNamespace(axes=[a, b], buttons=[int(c)], vector=SimpleNamespace(x=a, y=b)))
        for a, b, c in rows
    ]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def _protocol(tmp_path: Path, topics: dict[str, object]) -> Path:
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["topics"].update(topics)
    doc["alignment"] = {"delay_ms": 0}
    path = tmp_path / "my-lab.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_protocol_load_checks_every_mapping(tmp_path: Path) -> None:
    path = _protocol(
        tmp_path,
        {
            "user_cmd": {"topic": "/joy", "lin": "axes[1] *", "speed": "axes[0]"},
            "gaze": {"yaw": "atan2(vector.y, vector.x)"},
            "scans": {"topic": "/scan"},
        },
    )
    with pytest.raises(ProtocolError) as err:
        load_protocol(path)
    msg = str(err.value)
    assert str(path) in msg
    assert "role 'user_cmd', column 'lin'" in msg and "ends early" in msg
    assert "unknown column 'speed'" in msg
    assert "role 'gaze': a mapping needs 'topic" in msg
    assert "role 'scans' takes a topic name" in msg


def _foreign_session(root: Path) -> None:
    """The simulator's topics, but the driver on a Joy joystick (with the help button on it) and the gaze as a
    direction vector."""
    spec = SessionSpec(name="lab1", seconds=10.0, omit=("/user/cmd_vel", "/gaze", "/help_button"))
    folder = write_session(root, spec)
    doc = json.loads((folder / "ingest.json").read_text())
    j = ticks(50.0, spec.seconds, 0.002)
    phase = (j - T0_NS) / 1e9
    axes = [[float(np.cos(p)), float(np.sin(p))] for p in phase]
    buttons = [[int((p // 2) % 2)] for p in phase]
    doc["topics"]["/joystick"] = write_topic(
        folder,
        "/joystick",
        j + 2_000_000,
        j,
        {
            "header": header(j, "joy"),
            "axes": pa.array(axes, pa.list_(pa.float32())),
            "buttons": pa.array(buttons, pa.list_(pa.int32())),
        },
    )
    g = ticks(30.0, spec.seconds, 0.005)
    gp = (g - T0_NS) / 1e9
    vec = [{"x": float(np.cos(0.5 * np.sin(p))), "y": float(np.sin(0.5 * np.sin(p))), "z": 0.0} for p in gp]
    doc["topics"]["/gaze/direction"] = write_topic(
        folder, "/gaze/direction", g + 2_000_000, g, {"header": header(g, "camera"), "vector": pa.array(vec, VEC3)}
    )
    (folder / "ingest.json").write_text(json.dumps(doc))


def test_a_foreign_chair_syncs_by_editing_only_the_protocol(tmp_path: Path) -> None:
    _foreign_session(tmp_path / "ing")
    protocol = load_protocol(
        _protocol(
            tmp_path,
            {
                "user_cmd": {"topic": "/joystick", "lin": "axes[1] * 0.6", "ang": "axes[0] * 0.8"},
                "gaze": {"topic": "/gaze/direction", "yaw": "atan2(vector.y, vector.x)", "valid": "isfinite(vector.x)"},
                "help": {"topic": "/joystick", "value": "buttons[0] > 0"},
            },
        )
    )
    (path,) = sync_all(tmp_path / "ing", tmp_path / "out", protocol)
    df = pl.read_parquet(path)
    user_t = df["features_t_ns"].to_numpy() - df["age_user_cmd_ns"].to_numpy() - 2_000_000
    phase = (user_t - T0_NS) / 1e9
    np.testing.assert_allclose(df["user_ang"].to_numpy(), np.cos(phase).astype(np.float32) * 0.8, rtol=1e-6)
    np.testing.assert_allclose(df["user_lin"].to_numpy(), np.sin(phase).astype(np.float32) * 0.6, rtol=1e-5, atol=1e-7)
    gaze_t = df["features_t_ns"].to_numpy() - df["age_gaze_ns"].to_numpy() - 2_000_000
    np.testing.assert_allclose(df["gaze_yaw"].to_numpy(), 0.5 * np.sin((gaze_t - T0_NS) / 1e9), atol=1e-9)
    assert df["gaze_ok"].all()
    help_t = df["t_ns"].to_numpy() - df["age_help_ns"].to_numpy() - 2_000_000
    np.testing.assert_array_equal(df["help"].to_numpy(), (((help_t - T0_NS) / 1e9) // 2) % 2 == 1)


def test_a_joy_joystick_works_by_its_type_defaults(tmp_path: Path) -> None:
    _foreign_session(tmp_path / "ing")
    topics = {"user_cmd": "/joystick", "gaze": "/gaze/direction", "help": "/joystick"}
    protocol = load_protocol(_protocol(tmp_path, topics))
    (path,) = sync_all(tmp_path / "ing", tmp_path / "out", protocol)
    df = pl.read_parquet(path)
    user_t = df["features_t_ns"].to_numpy() - df["age_user_cmd_ns"].to_numpy() - 2_000_000
    np.testing.assert_allclose(df["user_ang"].to_numpy(), np.cos((user_t - T0_NS) / 1e9).astype(np.float32), rtol=1e-6)
    assert df["gaze_ok"].all()


def test_an_unknown_field_names_the_protocol_role_and_the_topics_fields(tmp_path: Path) -> None:
    _foreign_session(tmp_path / "ing")
    path = _protocol(
        tmp_path,
        {
            "user_cmd": {"topic": "/joystick", "lin": "axis[1]", "ang": "axes[0]"},
            "gaze": "/gaze/direction",
            "help": "/joystick",
        },
    )
    with pytest.raises(DataError) as err:
        sync_all(tmp_path / "ing", tmp_path / "out", replace(load_protocol(path), alignment=Alignment(0.0)))
    msg = str(err.value)
    assert "role 'user_cmd'" in msg and str(path) in msg
    assert "user_lin (axis[1])" in msg
    assert "axes[i]" in msg and "buttons[i]" in msg and "header.frame_id" in msg


def test_mounts_from_the_protocol_where_the_log_has_no_tf(tmp_path: Path) -> None:
    from tests.helpers.ingested import SCANNERS

    spec = SessionSpec(name="s1", seconds=5.0, omit=("/tf_static",))
    write_session(tmp_path / "ing", spec)
    bare = _protocol(tmp_path, {})
    with pytest.raises(DataError, match=r"no mount for scanner\(s\).*scan: mounts"):
        sync_all(tmp_path / "ing", tmp_path / "out", load_protocol(bare))
    doc = yaml.safe_load(bare.read_text())
    doc["scan"]["mounts"] = {topic: {"x": x, "y": y, "yaw": yaw} for topic, _, x, y, yaw in SCANNERS}
    bare.write_text(yaml.safe_dump(doc))
    sync_all(tmp_path / "ing", tmp_path / "out", load_protocol(bare))
    diag = json.loads((tmp_path / "out" / "s1.sync.json").read_text())
    got = {s["topic"]: (s["mount_x"], s["mount_y"], s["mount_yaw"]) for s in diag["scanners"]}
    assert got == {topic: (x, y, yaw) for topic, _, x, y, yaw in SCANNERS}
    doc["scan"]["mounts"] = {"/scan_back": {"x": 1}}
    bare.write_text(yaml.safe_dump(doc))
    with pytest.raises(ProtocolError, match=r"scan.mounts./scan_back"):
        load_protocol(bare)


def test_the_chair_reads_a_plan_columns_from_decoded_messages() -> None:
    from ladpipe.runtime.fields import ColumnReader
    from ladpipe.sync.plan import compile_plan

    plan = compile_plan(load_protocol("generalisation-2019"))
    user = plan.stream("user_cmd")
    assert user is not None
    reader = ColumnReader(user.columns)
    twist = SimpleNamespace(linear=SimpleNamespace(x=0.5), angular=SimpleNamespace(z=-0.2))
    assert reader.read(twist) == {"user_lin": 0.5, "user_ang": -0.2}
    stamped = SimpleNamespace(twist=twist)
    assert ColumnReader(user.columns).read(stamped) == {"user_lin": 0.5, "user_ang": -0.2}
    joy = SimpleNamespace(axes=[0.25, 1.0], buttons=[1])
    assert ColumnReader(user.columns).read(joy) == {"user_lin": 1.0, "user_ang": 0.25}
    gaze = plan.stream("gaze")
    assert gaze is not None
    vec = SimpleNamespace(vector=SimpleNamespace(x=0.0, y=1.0))
    got = ColumnReader(gaze.columns).read(vec)
    assert got["gaze_yaw"] == pytest.approx(math.pi / 2) and got["gaze_valid"] == 1.0
    assert "gaze_confidence" not in got
