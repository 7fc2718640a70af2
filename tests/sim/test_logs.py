"""The simulator's logs: readable by rosbags and mcap, counts and rates as configured, deterministic."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from ladpipe.sessions import Session
from ladpipe.sim import TOPICS, SimConfig, simulate_experiment
from tests.helpers.simlog import SHORT, read_log, stamp_ns, times

CFG = SimConfig()


def test_mcap_reader_decodes_every_message_with_embedded_schemas(sim_dir: Path) -> None:
    path = sim_dir / "train-A.mcap"
    counts: dict[str, int] = {}
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        summary = reader.get_summary()
        assert summary is not None
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
        gaze_schema = next(s for s in summary.schemas.values() if s.name == "ladpipe_msgs/msg/GazeEstimate")
        assert b"MSG: std_msgs/Header" in gaze_schema.data and b"bool valid" in gaze_schema.data
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert decoded is not None
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert set(counts) == {t.name for t in TOPICS}
    truth = json.loads(meta["ladpipe.sim"]["truth"])
    assert truth["seed"] == 7 and truth["noise_std"] == CFG.demonstrator.noise_std


def test_counts_and_rates_match_the_config(sim_dir: Path, sessions: dict[str, Session]) -> None:
    log = read_log(sim_dir / "train-A.mcap")
    duration = sessions["train-A"].extra["sim"]["duration_s"]
    steps = round(duration * CFG.rates.physics)
    for topic in ("/odom", "/cmd_vel", "/user/cmd_vel", "/assist/cmd_vel"):
        assert len(log[topic]) == steps, topic
    per_scan = CFG.rates.physics / CFG.rates.scan
    for topic in ("/scan_front_left", "/scan_front_right", "/scan_back", "/help_button"):
        assert len(log[topic]) == int(np.ceil(steps / per_scan)), topic
        rate = (len(log[topic]) - 1) / ((times(log[topic])[-1] - times(log[topic])[0]) / 1e9)
        assert rate == pytest.approx(CFG.rates.scan, rel=0.01)
    assert len(log["/tf_static"]) == 1
    assert [tf.child_frame_id for tf in log["/tf_static"][0][1].transforms] == [
        f"scanner_{m[0]}" for m in CFG.scanner.mounts
    ]
    # Gaze: ~30 Hz while not dropped out.
    g = times(log["/gaze"])
    gaps = np.diff(g) / 1e9
    normal = gaps[gaps < 0.2]
    assert 1.0 / normal.mean() == pytest.approx(CFG.rates.gaze, rel=0.05)


def test_laserscans_look_like_a_hokuyo(sim_dir: Path) -> None:
    log = read_log(sim_dir / "train-A.mcap")
    sc = CFG.scanner
    for topic in ("/scan_front_left", "/scan_back"):
        msg = log[topic][5][1]
        r = np.asarray(msg.ranges)
        assert r.shape == (sc.n_beams,) and r.dtype == np.float32
        assert np.isnan(r).any(), "beams into the chair's own footprint read NaN"
        finite = r[np.isfinite(r)]
        assert finite.min() >= sc.range_min and finite.max() <= sc.range_max
        assert np.degrees(msg.angle_max - msg.angle_min) == pytest.approx(sc.fov_deg, abs=0.5)
        assert msg.header.frame_id == f"scanner_{topic.removeprefix('/scan_')}"


def test_assist_stamps_come_from_the_remote_clock(sim_dir: Path, sessions: dict[str, Session]) -> None:
    log = read_log(sim_dir / "train-A.mcap")
    truth = sessions["train-A"].extra["sim"]
    log_t = times(log["/assist/cmd_vel"])
    stamps = np.array([stamp_ns(m.header) for _, m in log["/assist/cmd_vel"]])
    send = log_t - round(truth["assist_latency_s"] * 1e9)
    start = sessions["train-A"].extra["sim"]
    offset = (stamps - send) / 1e9
    assert offset[0] == pytest.approx(truth["clock_offset_s"], abs=1e-6)
    drift = (offset[-1] - offset[0]) / ((send[-1] - send[0]) / 1e9) * 1e6
    assert drift == pytest.approx(truth["clock_drift_ppm"], abs=0.5)
    assert start["clock_offset_s"] != 0.0


def test_no_help_sessions_have_no_demonstrator(sim_dir: Path, sessions: dict[str, Session]) -> None:
    log = read_log(sim_dir / "test-C-track1-nohelp.mcap")
    assert "/assist/cmd_vel" not in log
    assert not any(m.data for _, m in log["/help_button"])
    assert sessions["test-C-track1-nohelp"].demonstrator == "none"
    assert sessions["test-C-track1-help"].role == "test" and sessions["test-C-track1-help"].track == "track1"
    assert len(sessions["test-C-track1-help"].extra["sim"]["goals"]) == 10


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path, sim_dir: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for out, seed in ((a, 7), (b, 8)):
        simulate_experiment(out, minutes=1.0, seed=seed, config=SHORT, sessions=["practice-A"], plots=False)
    again = tmp_path / "again"
    simulate_experiment(again, minutes=1.0, seed=7, config=SHORT, sessions=["practice-A"], plots=False)
    assert (a / "practice-A.mcap").read_bytes() == (again / "practice-A.mcap").read_bytes()
    assert (a / "practice-A.mcap").read_bytes() != (b / "practice-A.mcap").read_bytes()
    assert (a / "sessions.yaml").read_text() == (again / "sessions.yaml").read_text()


@pytest.mark.parametrize("fmt", ["bag", "db3"])
def test_other_formats_hold_the_same_messages(tmp_path: Path, fmt: str) -> None:
    simulate_experiment(tmp_path / "m", minutes=0.5, seed=1, config=SHORT, sessions=["practice-A"], plots=False)
    simulate_experiment(
        tmp_path / fmt, minutes=0.5, seed=1, fmt=fmt, config=SHORT, sessions=["practice-A"], plots=False
    )
    name = "practice-A.bag" if fmt == "bag" else "practice-A"
    ref = read_log(tmp_path / "m" / "practice-A.mcap")
    got = read_log(tmp_path / fmt / name)
    assert {k: len(v) for k, v in got.items()} == {k: len(v) for k, v in ref.items()}
    assert np.array_equal(times(got["/odom"]), times(ref["/odom"]))
    g_ref, g_got = ref["/gaze"][3][1], got["/gaze"][3][1]
    assert (g_got.yaw, g_got.valid, stamp_ns(g_got.header)) == (
        g_ref.yaw,
        g_ref.valid,
        stamp_ns(g_ref.header),
    )
    s_ref, s_got = ref["/scan_back"][2][1], got["/scan_back"][2][1]
    assert np.array_equal(np.asarray(s_got.ranges), np.asarray(s_ref.ranges), equal_nan=True)
