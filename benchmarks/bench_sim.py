"""Benchmark: simulating and writing one training session vs only serialising the same messages.

Run: ``.venv/bin/python benchmarks/bench_sim.py [--quick] [--minutes M]``.
Prints the wall time of the simulation (physics, sensors, people), of writing the MCAP log, and the
baseline: building and CDR-serialising the very same messages without simulating or writing.
The target is 10 simulated minutes in at most 30 s on one core.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ladpipe.sim import SessionSpec, SimConfig, load_course, ros2_typestore, run_session
from ladpipe.sim.ros import iter_messages, topics_for
from ladpipe.sim.writers import write_log


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="2 simulated minutes instead of 10")
    ap.add_argument("--minutes", type=float, default=None)
    args = ap.parse_args()
    minutes = args.minutes or (2.0 if args.quick else 10.0)
    cfg = SimConfig()
    spec = SessionSpec(
        id="bench",
        course="A",
        duration_s=60 * minutes,
        goals=None,
        help_allowed=True,
        start_ns=cfg.clock.start_ns,
        seed=0,
        index=1,
    )
    course = load_course("A")
    t0 = time.perf_counter()
    trace = run_session(spec, course, cfg)
    t_sim = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_log(Path(tmp) / "bench.mcap", "mcap", topics_for(trace), iter_messages(trace, cfg), {})
        t_write = time.perf_counter() - t0
        size = (Path(tmp) / "bench.mcap").stat().st_size
    store = ros2_typestore()
    types = {t.name: t.msgtype for t in topics_for(trace)}
    t0 = time.perf_counter()
    n = 0
    for _, topic, msg in iter_messages(trace, cfg):
        store.serialize_cdr(msg, types[topic])
        n += 1
    t_base = time.perf_counter() - t0
    total = t_sim + t_write
    print(f"simulated {minutes:g} min on course A: {n} messages, {size / 1e6:.1f} MB MCAP")
    print(f"  simulate          {t_sim:7.2f} s")
    print(f"  write MCAP        {t_write:7.2f} s")
    print(
        f"  total             {total:7.2f} s  ({total / minutes * 10:.1f} s per 10 simulated min, target 30)"
    )
    print(f"  baseline: build + serialise the same messages only {t_base:7.2f} s")
    print(f"  ratio total / baseline {total / t_base:5.2f}x")


if __name__ == "__main__":
    main()
