"""Benchmark: ladpipe's causal sampling onto the grid against the bare polars ``join_asof`` of the same inputs.

Synthetic streams at the simulator's contract rates (3 scans at 10 Hz as row indices, gaze 30 Hz, three twists and
odometry at 50 Hz, help 10 Hz: 270 messages/s) over one long recording. Both sides get the same sorted rows (the
same buffers) and the same rule: the latest sample at or before each sample time, at most the stream's maximum
age old. The baseline's frames carry polars' sorted flag and get one backward ``join_asof`` per stream with that
tolerance and nothing else. ladpipe takes each stream's sample indices with ``ladpipe.runtime.sampling``'s
``latest_at_or_before`` (the rule the chair shares) and gathers the values as ``sample_session`` does, with the
features at the tick minus a reaction delay, plus the gaze verdict and the odometry yaw. Repeats alternate bare
and ladpipe; the best of each is compared.
Memory: the kernel's peak resident memory above the inputs (high-water mark reset first), each side run once in
a child process whose allocator returns freed memory at once.

    .venv/bin/python benchmarks/bench_sync.py            # 67 h = 65.1 M input rows (the issue's ~65 M)
    .venv/bin/python benchmarks/bench_sync.py --quick    # 3 h, a few seconds
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa

from ladpipe.runtime.sampling import latest_at_or_before
from ladpipe.sync.diagnostics import topic_quality
from ladpipe.sync.grid import make_grid

PERIOD_NS = 250_000_000
DELAY_NS = 258_000_000
#: (name, rate Hz, value columns, taken at the tick (target, state) or delayed, max age ms)
STREAMS = (
    ("scan0", 10, ("_idx",), False, 150),
    ("scan1", 10, ("_idx",), False, 150),
    ("scan2", 10, ("_idx",), False, 150),
    ("gaze", 30, ("gaze_yaw", "gaze_confidence", "gaze_valid"), False, 500),
    ("user_cmd", 50, ("user_lin", "user_ang"), False, 100),
    ("assist_cmd", 50, ("assist_lin", "assist_ang"), True, 100),
    ("help", 10, ("help",), True, 1000),
    ("joint_cmd", 50, ("joint_lin", "joint_ang"), False, 100),
    ("odom", 50, ("x", "y", "_qx", "_qy", "_qz", "_qw"), False, 100),
)


def _rss_kib(field: str) -> int:
    """``VmRSS`` or ``VmHWM`` (peak) of this process, KiB."""
    text = Path("/proc/self/status").read_text()
    return int(text.split(f"{field}:", 1)[1].split()[0])


def _measure(fn: Callable[[], Any]) -> tuple[float, float, int]:
    """Wall time, process CPU time (all threads) and peak RSS above the RSS before ``fn`` ran, in bytes.

    The peak is the kernel's high-water mark, reset first (``/proc/self/clear_refs``), so no sampling thread
    competes with the timed code.
    """
    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")
    base = _rss_kib("VmRSS")
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    peak = _rss_kib("VmHWM")
    del out
    gc.collect()
    return dt, dc, (peak - base) * 1024


def make_streams(hours: float, seed: int = 0) -> dict[str, pl.DataFrame]:
    """Sorted synthetic streams, without polars' sorted flag (as ``sync_session`` builds them)."""
    rng = np.random.default_rng(seed)
    span = round(hours * 3600e9)
    out: dict[str, pl.DataFrame] = {}
    for k, (name, rate, cols, _, _) in enumerate(STREAMS):
        n = int(hours * 3600 * rate)
        jitter = rng.integers(0, 2_000_000, n)
        t = np.arange(n, dtype=np.int64) * (span // n) + 1_000_000 * k + jitter
        t.sort()
        data: dict[str, Any] = {"t_ns": t}
        for c in cols:
            if c == "_idx":
                data[f"{name}_idx"] = np.arange(n, dtype=np.int64)
            elif c in ("gaze_valid", "help"):
                data[c] = rng.random(n) < 0.8
            else:
                data[c] = rng.standard_normal(n)
        out[name] = pl.DataFrame(data)
    return out


def bare(grid: pl.DataFrame, streams: dict[str, pl.DataFrame]) -> list[pl.DataFrame]:
    delayed = grid.with_columns((pl.col("t_ns") - DELAY_NS).set_sorted())
    return [
        (grid if at_tick else delayed).join_asof(
            streams[name],
            on="t_ns",
            strategy="backward",
            tolerance=age * 1_000_000,
            check_sortedness=False,
        )
        for name, _, _, at_tick, age in STREAMS
    ]


def ladpipe_sample(grid: pl.DataFrame, streams: dict[str, pl.DataFrame]) -> dict[str, pa.Array]:
    """As ``sample_session`` samples: indices by the shared rule, values gathered, gaze verdict and yaw."""
    ticks = grid.get_column("t_ns").to_numpy()
    query = ticks - DELAY_NS
    out: dict[str, pa.Array] = {}
    for name, _, cols, at_tick, age in STREAMS:
        frame = streams[name]
        at = ticks if at_tick else query
        idx, ages = latest_at_or_before(frame.get_column("t_ns").to_numpy(), at, age * 1_000_000)
        table = frame.select([c if c != "_idx" else f"{name}_idx" for c in cols]).to_arrow()
        where = pa.array(np.maximum(idx, 0), pa.int64(), mask=idx < 0)
        for c in table.column_names:
            out[c] = table.column(c).combine_chunks().take(where)
        out[f"age_{name}"] = pa.array(ages, pa.int64(), mask=idx < 0)
    gaze = pl.DataFrame({k: pl.from_arrow(out[k]) for k in ("gaze_yaw", "gaze_confidence", "gaze_valid", "age_gaze")})
    ok = (
        pl.col("age_gaze").is_not_null()
        & pl.col("gaze_yaw").is_finite()
        & pl.col("gaze_valid")
        & (pl.col("age_gaze") <= 150_000_000)
        & (pl.col("gaze_confidence") >= 0.5)
    )
    out["gaze_ok"] = gaze.select(ok.fill_null(False)).to_series().to_arrow()
    q = {k: out[k].to_numpy(zero_copy_only=False) for k in ("_qx", "_qy", "_qz", "_qw")}
    out["yaw"] = pa.array(
        np.arctan2(2.0 * (q["_qw"] * q["_qz"] + q["_qx"] * q["_qy"]), 1.0 - 2.0 * (q["_qy"] ** 2 + q["_qz"] ** 2))
    )
    return out


def _inputs(hours: float) -> tuple[dict[str, pl.DataFrame], dict[str, pl.DataFrame], pl.DataFrame]:
    streams = make_streams(hours)
    flagged = {k: s.with_columns(pl.col("t_ns").set_sorted()) for k, s in streams.items()}  # shares buffers
    start = max(int(s["t_ns"][0]) for s in streams.values()) + DELAY_NS
    end = min(int(s["t_ns"][-1]) for s in streams.values())
    return streams, flagged, make_grid(start, end, PERIOD_NS)


def _runs(
    streams: dict[str, pl.DataFrame], flagged: dict[str, pl.DataFrame], grid: pl.DataFrame
) -> dict[str, Callable[[], Any]]:
    return {"bare": lambda: bare(grid, flagged), "ladpipe": lambda: ladpipe_sample(grid, streams)}


def _memory(hours: float) -> dict[str, int]:
    """Each side's peak above the inputs, run once each in a child whose allocator returns freed memory at
    once (polars' jemalloc otherwise keeps it, so a second run would reuse pages and look free)."""
    env = {**os.environ, "_RJEM_MALLOC_CONF": "dirty_decay_ms:0,muzzy_decay_ms:0"}
    cmd = [sys.executable, __file__, "--hours", str(hours), "--memory-child"]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout
    return {k: int(v) for k, v in json.loads(out.strip().splitlines()[-1]).items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=67.0)
    ap.add_argument("--quick", action="store_true", help="3 hours")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--memory-child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    hours = 3.0 if args.quick else args.hours
    if args.memory_child:
        runs = _runs(*_inputs(hours))
        print(json.dumps({k: _measure(fn)[2] for k, fn in runs.items()}))
        return
    t0 = time.perf_counter()
    streams, flagged, grid = _inputs(hours)
    rows = sum(s.height for s in streams.values())
    in_mib = sum(s.estimated_size() for s in streams.values()) / 2**20
    print(
        f"inputs: {hours:g} h, {rows / 1e6:.1f} M rows ({in_mib:.0f} MiB), grid {grid.height} ticks, "
        f"built in {time.perf_counter() - t0:.1f} s; polars {pl.__version__}, threads {pl.thread_pool_size()}, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    runs = _runs(streams, flagged, grid)
    results: dict[str, list[tuple[float, float, int]]] = {k: [] for k in runs}
    for _ in range(args.repeats):
        for k, fn in runs.items():
            results[k].append(_measure(fn))
    base_wall = min(r[0] for r in results["bare"])
    base_cpu = min(r[1] for r in results["bare"])
    quality = min(
        _measure(lambda: [topic_quality(s["t_ns"].to_numpy(), None) for s in streams.values()])[0]
        for _ in range(args.repeats)
    )
    memory = _memory(hours)
    for k, v in results.items():
        wall, cpu = min(r[0] for r in v), min(r[1] for r in v)
        print(
            f"{k:>8}: best {wall:.3f} s wall ({wall / base_wall:.2f}x bare), {cpu:.3f} s CPU "
            f"({cpu / base_cpu:.2f}x), of {args.repeats}; peak +{memory[k] / 2**20:.0f} MiB above inputs"
        )
    print("target: ladpipe <= 1.5x bare join_asof")
    print(f"quality pass (sync's diagnostics, outside both; it supplies the proof): best {quality:.3f} s")


if __name__ == "__main__":
    main()
