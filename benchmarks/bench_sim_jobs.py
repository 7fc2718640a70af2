"""Benchmark: ``simulate_experiment`` with ``--jobs 2`` against ``--jobs 1`` in the same run, rounds interleaved.

Run: ``.venv/bin/python benchmarks/bench_sim_jobs.py [--minutes M] [--rounds R] [--policy DIR]``.
Without ``--policy`` it simulates the default experiment (``dvc repro``'s simulate stage); with an artifact
folder it simulates the closed loop (``--tests-only --repeats 3``, the closed_loop stage). Prints, per run,
the wall time and the CPU seconds of this process and its worker processes together, then the median
ratios jobs 2 / jobs 1, and checks that both wrote the same bytes. The wall ratio only means something on
an otherwise idle machine: with the kernel's autogroup scheduling another session's load takes its share
of the cores whatever the number of workers here.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ladpipe.sim import simulate_experiment  # noqa: E402


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _run(out: Path, jobs: int, minutes: float, policy: Path | None) -> tuple[float, float]:
    kw = {"tests_only": True, "repeats": 3, "policy": policy} if policy is not None else {}
    c0, t0 = _cpu(), time.perf_counter()
    simulate_experiment(out, minutes=minutes, seed=0, jobs=jobs, **kw)  # type: ignore[arg-type]
    return time.perf_counter() - t0, _cpu() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--minutes", type=float, default=10.0, help="training minutes (default: params.yaml's 10)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--policy", type=Path, default=None, help="an artifact folder: time the closed loop")
    args = ap.parse_args()
    walls: dict[int, list[float]] = {1: [], 2: []}
    cpus: dict[int, list[float]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for jobs in (1, 2):
                out = Path(tmp) / f"r{r}-j{jobs}"
                wall, cpu = _run(out, jobs, args.minutes, args.policy)
                walls[jobs].append(wall)
                cpus[jobs].append(cpu)
                print(f"round {r + 1} jobs {jobs}: wall {wall:6.1f} s, CPU {cpu:6.1f} s")
        one, two = Path(tmp) / "r0-j1", Path(tmp) / "r0-j2"
        same = all(f.read_bytes() == (two / f.name).read_bytes() for f in one.iterdir())
    w = statistics.median(walls[2]) / statistics.median(walls[1])
    c = statistics.median(cpus[2]) / statistics.median(cpus[1])
    print(f"jobs 2 / jobs 1: wall {w:.2f}x, CPU {c:.2f}x; same bytes: {same}")


if __name__ == "__main__":
    main()
