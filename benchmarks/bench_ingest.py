"""Benchmark `ladpipe ingest` against rosbags and mcap_ros2, as whole processes, in one run.

Generates a synthetic wheelchair log (40 Hz 360-beam LaserScan, two 50 Hz Twists, 10 Hz Bool, 30 Hz gaze:
180 messages/s, so 648,000 in 60 minutes) as MCAP, ROS 1 .bag and ROS 2 .db3, then times each reader
as a separate process and reports wall time, peak RSS and the ratios. A second, longer log checks that
peak RSS does not grow with length.

    .venv/bin/python benchmarks/bench_ingest.py              # 5-minute log (quick)
    .venv/bin/python benchmarks/bench_ingest.py --minutes 60 --long-minutes 240
    .venv/bin/python benchmarks/bench_ingest.py --camera-minutes 2.5 --minutes 0 --long-minutes 0

The camera case (``--camera-minutes``) records a 320x240 rgb8 ``sensor_msgs/msg/Image`` at 15 Hz beside the
generalisation-2019 protocol's topics (three 10 Hz scanners, the driver's and the executed Twists, help, gaze)
in one MCAP with zstd chunks, and times ``ladpipe ingest --protocol generalisation-2019`` against ingesting
every topic and against the ``mcap`` reader decoding the same topics through its topic filter.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from mcap.writer import Writer as McapWriter
from rosbags.rosbag1 import Writer as Bag1Writer
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Bag2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

GAZE = "std_msgs/Header header\nfloat32 yaw\nfloat32 pitch\nfloat32 confidence\nbool valid\n"
GAZE_TYPE = "ladpipe_msgs/msg/GazeEstimate"
STREAMS = [  # topic, type, rate (Hz)
    ("/scan", "sensor_msgs/msg/LaserScan", 40),
    ("/user/cmd_vel", "geometry_msgs/msg/Twist", 50),
    ("/cmd_vel", "geometry_msgs/msg/Twist", 50),
    ("/help_button", "std_msgs/msg/Bool", 10),
    ("/gaze", GAZE_TYPE, 30),
]
CAMERA = ("/camera/image_raw", "sensor_msgs/msg/Image", 15)
CAMERA_STREAMS = [
    ("/scan_front_left", "sensor_msgs/msg/LaserScan", 10),
    ("/scan_front_right", "sensor_msgs/msg/LaserScan", 10),
    ("/scan_back", "sensor_msgs/msg/LaserScan", 10),
    ("/user/cmd_vel", "geometry_msgs/msg/Twist", 50),
    ("/cmd_vel", "geometry_msgs/msg/Twist", 50),
    ("/help_button", "std_msgs/msg/Bool", 10),
    ("/gaze", GAZE_TYPE, 30),
    CAMERA,
]
PROTOCOL = "generalisation-2019"
WIDTH, HEIGHT = 320, 240
T0 = 1_700_000_000_000_000_000
PY = sys.executable
LADPIPE = str(Path(PY).with_name("ladpipe"))
# Every process runs as installed packages do: from compiled bytecode (pip compiles site-packages at install; an
# editable ladpipe under PYTHONDONTWRITEBYTECODE would recompile its modules in every run, ~0.03 s CPU here).
# The cache lives in a temporary folder, filled by each command's first run (the minimum of the runs is reported).
_PYCACHE = tempfile.mkdtemp(prefix="bench-ingest-pyc-")
ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"} | {"PYTHONPYCACHEPREFIX": _PYCACHE}


def _store(ros1: bool) -> Typestore:
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg(GAZE, GAZE_TYPE))
    return ts


def _templates(ts: Typestore, ros1: bool) -> dict[str, tuple[bytes, dict[str, int]]]:
    """One serialised message per type and the byte offsets to patch (found by their marker values)."""
    T = ts.types
    V = T["geometry_msgs/msg/Vector3"]
    kw = {"seq": 0} if ros1 else {}
    hdr = T["std_msgs/msg/Header"](
        **kw,
        stamp=T["builtin_interfaces/msg/Time"](sec=0x5EC0, nanosec=0x5EC1),
        frame_id="scanner_front_left",
    )
    msgs = {
        "sensor_msgs/msg/LaserScan": T["sensor_msgs/msg/LaserScan"](
            header=hdr,
            angle_min=-2.1,
            angle_max=2.1,
            angle_increment=0.0061,
            time_increment=0.0,
            scan_time=0.025,
            range_min=0.02,
            range_max=5.6,
            ranges=np.full(360, 123.25, np.float32),
            intensities=np.zeros(0, np.float32),
        ),
        "geometry_msgs/msg/Twist": T["geometry_msgs/msg/Twist"](
            linear=V(x=123.25, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0)
        ),
        "std_msgs/msg/Bool": T["std_msgs/msg/Bool"](data=False),
        GAZE_TYPE: T[GAZE_TYPE](header=hdr, yaw=123.25, pitch=0.0, confidence=1.0, valid=True),
        "sensor_msgs/msg/Image": T["sensor_msgs/msg/Image"](
            header=hdr, height=HEIGHT, width=WIDTH, encoding="rgb8", is_bigendian=0, step=WIDTH * 3,
            data=np.zeros(WIDTH * HEIGHT * 3, np.uint8),
        ),
    }
    out = {}
    for typ, msg in msgs.items():
        raw = bytes(ts.serialize_ros1(msg, typ) if ros1 else ts.serialize_cdr(msg, typ))
        marks = {
            "stamp": raw.find(np.array([0x5EC0, 0x5EC1], "<u4").tobytes()),
            "f32": raw.find(np.float32(123.25).tobytes()),
            "f64": raw.find(np.float64(123.25).tobytes()),
        }
        out[typ] = (raw, marks)
    return out


def _messages(minutes: float, templates: dict[str, tuple[bytes, dict[str, int]]], streams=STREAMS):  # type: ignore[no-untyped-def]
    """Yield (topic, type, log_time, bytes) in log-time order, one second at a time."""
    rng = np.random.default_rng(0)
    frame = np.add.outer(np.arange(HEIGHT), np.arange(WIDTH * 3)).astype(np.uint8)  # a gradient that moves
    for second in range(int(minutes * 60)):
        items = []
        for topic, typ, rate in streams:
            for k in range(rate):
                t = T0 + second * 1_000_000_000 + k * (1_000_000_000 // rate) + hash(topic) % 997
                items.append((t, topic, typ))
        items.sort()
        for t, topic, typ in items:
            raw, marks = templates[typ]
            buf = bytearray(raw)
            if marks["stamp"] >= 0:
                at = marks["stamp"]
                buf[at : at + 8] = np.array([t // 10**9, t % 10**9], dtype="<u4").tobytes()
            if typ == "sensor_msgs/msg/LaserScan":
                at = marks["f32"]
                ranges = rng.random(360, dtype=np.float32) * 5.6
                ranges[rng.random(360) < 0.1] = np.inf
                buf[at : at + 1440] = ranges.tobytes()
            elif typ == "geometry_msgs/msg/Twist":
                at = marks["f64"]
                buf[at : at + 48] = rng.normal(size=6).tobytes()
            elif typ == "sensor_msgs/msg/Image":  # the pixels are the message's last bytes
                pixels = (frame + np.uint8(t // 50_000_000 % 256)) ^ rng.integers(0, 32, frame.shape, dtype=np.uint8)
                buf[len(buf) - pixels.size :] = pixels.tobytes()
            elif typ == "std_msgs/msg/Bool":
                buf[4 if len(buf) > 4 else 0] = second % 7 == 0
            else:
                at = marks["f32"]
                buf[at : at + 12] = rng.random(3, dtype=np.float32).tobytes()
            yield topic, typ, t, bytes(buf)


def write_logs(root: Path, minutes: float, formats: list[str]) -> dict[str, Path]:
    """The logs in ``root``: reused when ``root`` already holds them for this length (``--keep``)."""
    stamp = root / f".minutes-{minutes:g}"
    if stamp.exists():
        found = {"mcap": root / "log.mcap", "bag": root / "log.bag"}
        for db3 in (root / "log_db3").glob("*.db3"):
            found["db3"] = db3
        if all(f in found and found[f].exists() for f in formats):
            return {f: found[f] for f in formats}
    for old in root.glob(".minutes-*"):
        old.unlink()
    shutil.rmtree(root / "log_db3", ignore_errors=True)
    logs = _write_logs(root, minutes, formats)
    stamp.touch()
    return logs


def _write_mcap(path: Path, ts: Typestore, streams: list[tuple[str, str, int]],
                messages: Iterable[tuple[str, str, int, bytes]]) -> Path:
    """An MCAP of CDR ``messages`` ((topic, type, log time, bytes)) on ``streams``' channels, the mcap writer's
    defaults (zstd chunks)."""
    with path.open("wb") as f:
        w = McapWriter(f)
        w.start("ros2", "bench")
        ids: dict[str, int] = {}
        for topic, typ, _ in streams:
            sid = w.register_schema(typ, "ros2msg", ts.generate_msgdef(typ, ros_version=2)[0].encode())
            ids[topic] = w.register_channel(topic, "cdr", sid)
        for topic, _typ, t, raw in messages:
            w.add_message(ids[topic], log_time=t, data=raw, publish_time=t)
        w.finish()
    return path


def _write_logs(root: Path, minutes: float, formats: list[str]) -> dict[str, Path]:
    out: dict[str, Path] = {}
    if "mcap" in formats:
        ts = _store(False)
        out["mcap"] = _write_mcap(root / "log.mcap", ts, STREAMS, _messages(minutes, _templates(ts, False)))
    if "bag" in formats:
        ts, path = _store(True), root / "log.bag"
        with Bag1Writer(path) as w:
            conns = {topic: w.add_connection(topic, typ, typestore=ts) for topic, typ, _ in STREAMS}
            for topic, _typ, t, raw in _messages(minutes, _templates(ts, True)):
                w.write(conns[topic], t, raw)
        out["bag"] = path
    if "db3" in formats:
        ts, path = _store(False), root / "log_db3"
        with Bag2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
            conns = {topic: w.add_connection(topic, typ, typestore=ts) for topic, typ, _ in STREAMS}
            for topic, _typ, t, raw in _messages(minutes, _templates(ts, False)):
                w.write(conns[topic], t, raw)
        out["db3"] = next(path.glob("*.db3"))
    return out


def write_camera_log(root: Path, minutes: float) -> Path:
    """The camera case's MCAP (zstd chunks, the mcap writer's defaults), reused when ``root`` holds it."""
    path, stamp = root / "camera.mcap", root / f".camera-minutes-{minutes:g}"
    if stamp.exists() and path.exists():
        return path
    ts = _store(False)
    _write_mcap(path, ts, CAMERA_STREAMS, _messages(minutes, _templates(ts, False), CAMERA_STREAMS))
    stamp.touch()
    return path


MCAP_TOPICS = """
import sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
n = 0
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _ in reader.iter_decoded_messages(topics=sys.argv[2].split(",")):
        n += 1
print(n)
"""


def camera_case(root: Path, minutes: float, repeat: int, verbose: bool) -> None:
    """Protocol-only ingest of the camera log against every topic and against mcap's topic filter."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from ladpipe.protocol import load_protocol

    t0 = time.perf_counter()
    log = write_camera_log(root, minutes)
    topics = ",".join(load_protocol(PROTOCOL).read_topics())
    pixels = int(minutes * 60) * CAMERA[2] * WIDTH * HEIGHT * 3
    print(f"camera case: {minutes:g}-minute MCAP, {log.stat().st_size / 2**20:.0f} MiB with a {WIDTH}x{HEIGHT} "
          f"rgb8 image at {CAMERA[2]} Hz ({pixels / 2**20:.0f} MiB of pixels); written in "
          f"{time.perf_counter() - t0:.0f} s")
    out = root / "out-camera"
    cmds = {
        "ladpipe ingest (every topic)": ingest_cmd(log, out),
        f"ladpipe ingest --protocol {PROTOCOL}": [*ingest_cmd(log, out), "--protocol", PROTOCOL],
        "mcap iter_decoded_messages(topics=...)": [PY, "-c", MCAP_TOPICS, str(log), topics],
    }
    runs: dict[str, list[tuple[float, float, float]]] = {name: [] for name in cmds}
    written: dict[str, dict[str, int]] = {}
    for _ in range(repeat):
        for name, cmd in cmds.items():
            shutil.rmtree(out, ignore_errors=True)
            runs[name].append(run(cmd))
            if name.startswith("ladpipe"):
                written[name] = tree_bytes(out)
    print(f"{'reader':<48}{'wall s':>8}{'CPU s':>8}{'RSS MiB':>9}{'out MiB':>9}")
    res = {name: (min(r[0] for r in rs), min(r[1] for r in rs), max(r[2] for r in rs)) for name, rs in runs.items()}
    for name, (wall, cpu, rss) in res.items():
        size = f"{sum(written[name].values()) / 2**20:>9.1f}" if name in written else f"{'':>9}"
        print(f"{name:<48}{wall:>8.2f}{cpu:>8.2f}{rss:>9.0f}{size}")
        if verbose:
            print("  wall " + " ".join(f"{r[0]:.2f}" for r in runs[name]))
    every, only = res["ladpipe ingest (every topic)"], res[f"ladpipe ingest --protocol {PROTOCOL}"]
    image = written["ladpipe ingest (every topic)"].get("camera__image_raw.parquet", 0)
    print(f"  image topic's Parquet: {image / 2**20:.1f} MiB = {image / pixels:.3f}x its pixels (target <= 1.1)")
    print(f"  -> --protocol is {every[0] / only[0]:.1f}x faster than every topic (target >= 10), writes "
          f"{sum(written[f'ladpipe ingest --protocol {PROTOCOL}'].values()) / 2**20:.1f} MiB (target <= 20)")
    mcap = res["mcap iter_decoded_messages(topics=...)"]
    print(f"  -> --protocol is {mcap[0] / only[0]:.2f}x faster than mcap's topic filter (CPU {mcap[1] / only[1]:.2f}x)")


ROSBAGS = """
import sys
from collections.abc import Iterable
from pathlib import Path
from rosbags.highlevel import AnyReader
n = 0
with AnyReader([Path(sys.argv[1])]) as r:
    for conn, t, raw in r.messages():
        r.deserialize(raw, conn.msgtype); n += 1
print(n)
"""
MCAP_ROS2 = """
import sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
n = 0
with open(sys.argv[1], "rb") as f:
    for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
        n += 1
print(n)
"""


def run(cmd: list[str]) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds (user + sys, all threads) and peak RSS (MiB) of one child process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if status != 0:
        err = proc.stderr.read().decode() if proc.stderr else ""
        raise SystemExit(f"{cmd} failed: {err[-2000:]}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024


def tree_bytes(root: Path) -> dict[str, int]:
    """Bytes of each file under ``root`` (by name)."""
    return {p.name: p.stat().st_size for p in root.rglob("*") if p.is_file()}


def best(
    cmds: dict[str, list[str]], repeat: int, out: Path, sizes: dict[str, int] | None = None, verbose: bool = False
) -> dict[str, tuple[float, float, float]]:
    """Run the commands interleaved ``repeat`` times; min wall, min CPU and max RSS of each.

    ``sizes`` receives the file sizes ladpipe wrote (its output is removed before the next command).
    """
    runs: dict[str, list[tuple[float, float, float]]] = {name: [] for name in cmds}
    for _ in range(repeat):
        for name, cmd in cmds.items():
            shutil.rmtree(out, ignore_errors=True)
            runs[name].append(run(cmd))
            if sizes is not None and name == "ladpipe ingest":
                sizes.update(tree_bytes(out))
    if verbose:
        for name, rs in runs.items():
            print(f"  {name}: wall " + " ".join(f"{r[0]:.2f}" for r in rs))
    return {
        name: (min(r[0] for r in rs), min(r[1] for r in rs), max(r[2] for r in rs)) for name, rs in runs.items()
    }


def ingest_cmd(log: Path, out: Path) -> list[str]:
    return [LADPIPE, "ingest", str(log), "--out", str(out), "--no-progress"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=5.0, help="length of the main log")
    ap.add_argument(
        "--long-minutes", type=float, default=20.0, help="length of the RSS-flatness log (0: skip)"
    )
    ap.add_argument("--formats", default="mcap,bag,db3")
    ap.add_argument("--no-mcap-ros2", action="store_true", help="skip the (slow) mcap_ros2 baseline")
    ap.add_argument("--keep", type=Path, help="write logs here and keep them (reused if present)")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved runs per reader (min is reported)")
    ap.add_argument("--verbose", action="store_true", help="print every run's wall time")
    ap.add_argument("--camera-minutes", type=float, default=0.0, help="length of the camera case's log (0: skip)")
    args = ap.parse_args()
    formats = args.formats.split(",")
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench-ingest-"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        if args.camera_minutes > 0:
            camera_case(root, args.camera_minutes, args.repeat, args.verbose)
        if args.minutes <= 0:
            return
        t0 = time.perf_counter()
        logs = write_logs(root, args.minutes, formats)
        n = int(args.minutes * 60) * sum(r for *_, r in STREAMS)
        sizes = ", ".join(f"{k} {v.stat().st_size / 2**20:.0f} MiB" for k, v in logs.items())
        print(
            f"{args.minutes:g}-minute log, {n} messages ({sizes}); "
            f"written in {time.perf_counter() - t0:.0f} s"
        )
        print(f"min of {args.repeat} interleaved runs; CPU = user + sys of all threads")
        print(f"{'reader':<40}{'wall s':>8}{'CPU s':>8}{'RSS MiB':>9}{'MB/s':>8}")
        ours: dict[str, tuple[float, float, float]] = {}
        for fmt, log in logs.items():
            size = log.stat().st_size / 1e6
            out = root / f"out-{fmt}"
            cmds = {
                "ladpipe ingest": ingest_cmd(log, out),
                "rosbags AnyReader+deserialize": [PY, "-c", ROSBAGS, str(log)],
            }
            if fmt == "mcap" and not args.no_mcap_ros2:
                cmds["mcap_ros2 iter_decoded_messages"] = [PY, "-c", MCAP_ROS2, str(log)]
            written: dict[str, int] = {}
            res = best(cmds, args.repeat, out, written, args.verbose)
            for name, (wall, cpu, rss) in res.items():
                print(f"{fmt + ': ' + name:<40}{wall:>8.2f}{cpu:>8.2f}{rss:>9.0f}{size / wall:>8.1f}")
            ours[fmt] = res["ladpipe ingest"]
            parts = ", ".join(f"{k} {v / 2**20:.1f}" for k, v in sorted(written.items()) if k.endswith(".parquet"))
            print(f"  ladpipe wrote {sum(written.values()) / 2**20:.1f} MiB ({parts} MiB)")
            for name, (wall, cpu, _) in res.items():
                if name != "ladpipe ingest":
                    print(
                        f"  -> ladpipe is {wall / ours[fmt][0]:.2f}x faster than {name} on {fmt} "
                        f"(CPU {cpu / ours[fmt][1]:.2f}x)"
                    )
        if args.long_minutes > 0 and "mcap" in logs:
            long_root = root / "long"
            long_root.mkdir(exist_ok=True)
            long_log = write_logs(long_root, args.long_minutes, ["mcap"])["mcap"]
            wall, _cpu, rss = run(ingest_cmd(long_log, long_root / "out"))
            print(
                f"mcap {args.long_minutes:g}-minute log: ladpipe ingest {wall:.2f} s, "
                f"peak RSS {rss:.0f} MiB; "
                f"RSS ratio long/short = {rss / ours['mcap'][2]:.2f} (target <= 1.2)"
            )
    finally:
        shutil.rmtree(_PYCACHE, ignore_errors=True)
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
