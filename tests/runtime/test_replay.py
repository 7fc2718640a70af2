"""Replay a simulated session through an exported policy, as the chair would, from the CLI too."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import pytest

from ladpipe.cli import main
from ladpipe.errors import FormatError, UsageError
from ladpipe.replay import replay_log


def test_replay_reports_ticks_rmse_fallbacks_and_latency(built_policy: Path, sim_log: Path) -> None:
    result = replay_log(built_policy, sim_log, allow_unsigned=True)
    assert result["ticks"] > 20
    assert result["assisted"] + sum(result["fallbacks"].values()) == result["ticks"]
    assert result["assisted"] > 0
    rmse = result["rmse"]["assist_ang"]
    assert rmse["n"] > 0 and rmse["all"] is not None and rmse["all"] >= 0
    lat = result["latency_ms"]
    assert 0 < lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"]
    lo, hi = result["predictions"]["assisted_angular_range"]
    assert -0.5 <= lo <= hi <= 0.5  # the policy's own commands respect the manifest's limits


def test_cli_replay_json(built_policy: Path, sim_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        main(["replay", str(built_policy), str(sim_log), "--json", "--allow-unsigned"])
    assert done.value.code in (0, None)
    doc = json.loads(capsys.readouterr().out)
    assert doc["artifact"]["name"] == "assist-policy" and doc["ticks"] > 20


def test_replay_of_a_missing_log_is_one_clear_error(built_policy: Path, tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="log not found"):
        replay_log(built_policy, tmp_path / "nope.mcap", allow_unsigned=True)


@pytest.mark.parametrize("fmt", ["bag", "db3"])
def test_replay_gives_the_same_summary_in_every_log_format(
    built_policy: Path, sim_log: Path, fmt: str, tmp_path: Path
) -> None:
    """The simulator writes the same session as ROS 1 bag and ROS 2 .db3: replay reads each through the
    readers ingest uses and sees the same messages, so every figure but the timings is the same."""
    from ladpipe.sim import simulate_experiment

    simulate_experiment(tmp_path, minutes=0.2, seed=1, fmt=fmt, plots=False, sessions=["test-C-track2-help"])
    other = next(p for p in tmp_path.iterdir() if p.name.startswith("test-C-track2-help"))
    want = replay_log(built_policy, sim_log, allow_unsigned=True)
    got = replay_log(built_policy, other, allow_unsigned=True)
    for doc in (want, got):
        doc.pop("latency_ms")
        assert doc.pop("log")["complete"] is True
    assert got == want and got["ticks"] > 20


def _without(log: Path, topic: str, out: Path) -> Path:
    """A copy of an MCAP log without one topic (mcap's own reader and writer)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with log.open("rb") as src, out.open("wb") as dst:
        writer = Writer(dst)
        writer.start("ros2", "test")
        ids: dict[int, int] = {}
        for schema, channel, message in make_reader(src).iter_messages(log_time_order=True):
            if channel.topic == topic or schema is None:
                continue
            if channel.id not in ids:
                sid = writer.register_schema(schema.name, schema.encoding, schema.data)
                ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, sid)
            writer.add_message(ids[channel.id], message.log_time, message.data, message.publish_time)
        writer.finish()  # type: ignore[no-untyped-call]
    return out


def test_mounts_come_from_tf_and_a_fallback_is_said(
    built_policy: Path, sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mounts = replay_log(built_policy, sim_log, allow_unsigned=True)["mounts"]
    assert mounts and all(m["source"] == "tf" and "warning" not in m for m in mounts.values())
    bare = _without(sim_log, "/tf_static", tmp_path / "no-tf.mcap")
    result = replay_log(built_policy, bare, allow_unsigned=True)
    assert result["ticks"] > 20
    assert {m["source"] for m in result["mounts"].values()} == {"manifest"}
    assert all("used the artifact manifest's mount" in m["warning"] for m in result["mounts"].values())
    with pytest.raises(SystemExit):
        main(["replay", str(built_policy), str(bare), "--allow-unsigned"])
    err = capsys.readouterr().err
    assert err.count("warning:") == len(mounts) and "no transform from frame" in err


def test_replay_writes_every_tick_and_an_annotated_log(built_policy: Path, sim_log: Path, tmp_path: Path) -> None:
    """--out: one Parquet row per tick with what the chair sent; --mcap: the log's messages untouched plus the
    ROS 2 node's two topics, whose commands (read back with mcap's own reader and decoder) are the replay's."""
    import pyarrow.parquet as pq
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from ladpipe.replay.record import COMMAND_TOPIC, FALLBACK_TOPIC

    result = replay_log(built_policy, sim_log, allow_unsigned=True, ticks_out=tmp_path / "ticks.parquet",
                        mcap_out=tmp_path / "annotated.mcap")
    ticks = pq.read_table(tmp_path / "ticks.parquet").to_pydict()
    assert len(ticks["t_ns"]) == result["ticks"] and sum(ticks["assisted"]) == result["assisted"]
    assert all(b - a == 250_000_000 for a, b in itertools.pairwise(ticks["t_ns"]))
    assert {"age_scans_ns", "age_gaze_ns", "age_user_cmd_ns", "model_assist_ang", "std_assist_ang",
            "demonstrator_ang_at_tick", "demonstrator_ang_in_reaction", "reaction_exact"} <= set(ticks)
    assert all(a is None or 0 <= a <= 150_000_000 for a, ok in zip(ticks["age_scans_ns"], ticks["assisted"],
                                                                   strict=True) if ok)
    with sim_log.open("rb") as fh:
        original = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(fh).iter_messages(log_time_order=False)]
    with (tmp_path / "annotated.mcap").open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        copied, commands, reasons = [], [], []
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            if channel.topic == COMMAND_TOPIC[0]:
                assert schema is not None and schema.name == COMMAND_TOPIC[1]
                commands.append((message.log_time, decoded.linear.x, decoded.angular.z))
            elif channel.topic == FALLBACK_TOPIC[0]:
                reasons.append(decoded.data)
            else:
                copied.append((channel.topic, message.log_time, message.data))
    assert sorted(copied) == sorted(original)  # every message of the log, byte for byte
    assert commands == list(zip(ticks["t_ns"], ticks["linear"], ticks["angular"], strict=True))
    assert reasons == [r or "" for r in ticks["fallback"]]


def test_replay_never_writes_over_its_inputs(built_policy: Path, sim_log: Path, tmp_path: Path) -> None:
    before = sim_log.read_bytes()
    for kwargs in ({"mcap_out": sim_log}, {"ticks_out": built_policy / "manifest.json"},
                   {"ticks_out": tmp_path / "a", "mcap_out": tmp_path / "a"}):
        with pytest.raises(UsageError):
            replay_log(built_policy, sim_log, allow_unsigned=True, **kwargs)  # type: ignore[arg-type]
    assert sim_log.read_bytes() == before
