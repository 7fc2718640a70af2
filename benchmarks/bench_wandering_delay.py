"""Benchmark: sync's varying reaction delay on simulated demonstrators whose delay wanders (issue #26 item 1).

Per seed, the two training courses (A trains, B tests) are simulated with the delay wandering ``--swing`` either
side of 0.28 s (slow and faster sinusoids, ``--periods``), ingested, synced with the delay estimated and built
into a dataset by the tests' own ``wandering_pipeline`` (``tests/helpers/pipeline.py``). Reported
per seed and session, from the dataset's ``info.json``: the choice (steady or varying) and its sign-test z, the
path's RMS error against the simulator's truth at its knots, the share of knots whose band holds the truth and
the band's mean width; the truth test (the simulator's true function on the dataset's rows against the
demonstrator's noise) per split; and with ``--cell`` one small cell (SubSamp16 x Ridge, 2 trials) scored on the
test course along its own path and with the training courses' steady delay. ``--steady`` runs each seed once
more without the wander, for the same cell's test RMSE on a steady demonstrator.

    .venv/bin/python benchmarks/bench_wandering_delay.py --seeds 1 2 3 5 7 --swing 0.1 --cell
    .venv/bin/python benchmarks/bench_wandering_delay.py --seeds 1 2 3 5 7 --swing 0.08
    .venv/bin/python benchmarks/bench_wandering_delay.py --seeds 1 3 --swing 0.1 --periods 20 6
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ladpipe.dataset import load_dataset
from ladpipe.learn.cell import evaluate_cell
from ladpipe.learn.config import SweepParams

#: The pipeline the wandering-delay tests run (tests/helpers/pipeline.py), so that both measure the same thing.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.helpers.pipeline import truth_rmse, wandering_pipeline

SESSIONS = ["train-A", "train-B"]


def _cell(dataset: Path) -> dict[str, float]:
    params = SweepParams(trials=2, startup_trials=2, bootstrap=20, loco=False)
    m = evaluate_cell(load_dataset(dataset), "SubSamp16", "Ridge", params)["metrics"]
    out = {"test_rmse": float(m["test_rmse"])}
    if m.get("test_rmse_training_delay") is not None:
        out["test_rmse_training_delay"] = float(m["test_rmse_training_delay"])
    return out


def run(
    seed: int, swing: float, periods: tuple[float, float], *, minutes: float, cell: bool, work: Path
) -> dict[str, Any]:
    t0 = time.perf_counter()
    root = work / f"seed{seed}-swing{swing}-p{periods[0]:g}-{periods[1]:g}"
    dataset = wandering_pipeline(root, seed, swing, periods, minutes)["dataset"]
    info = json.loads((dataset / "info.json").read_text())
    noise = yaml.safe_load((root / "raw" / "sessions.yaml").read_text())["sessions"][0]["sim"]["noise_std"]
    varying = info["alignment"]["demonstrators"]["D1"]["varying"]
    out: dict[str, Any] = {
        "seed": seed, "swing_s": swing, "periods_s": list(periods), "chosen": varying["chosen"], "z": varying["z"],
        "steady_delay_ms": info["alignment"]["demonstrators"]["D1"]["delay_ms"], "sessions": {},
        "truth_over_noise": {s: round(truth_rmse(dataset, s) / noise, 3) for s in ("train", "test")},
    }
    for name in SESSIONS:
        path = info["alignment"]["sessions"][name].get("trajectory")
        if path is None:
            continue
        est, truth = np.asarray(path["delay_ms"]), np.asarray(path["truth_ms"])
        lo, hi = (np.asarray(b) for b in path["band_ms"])
        out["sessions"][name] = {
            "rms_error_ms": round(float(np.sqrt(np.mean((est - truth) ** 2))), 1),
            "coverage": round(float(np.mean((lo <= truth) & (truth <= hi))), 3),
            "band_width_ms": round(float(np.mean(hi - lo)), 1),
        }
    if cell:
        out["cell"] = _cell(dataset)
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 5, 7])
    ap.add_argument("--swing", type=float, default=0.1, help="the delay wanders this far either side (s)")
    ap.add_argument("--periods", type=float, nargs=2, default=[40.0, 11.0], help="slow and faster period (s)")
    ap.add_argument("--minutes", type=float, default=3.0, help="minutes per course")
    ap.add_argument("--cell", action="store_true", help="score SubSamp16 x Ridge along the paths and steady")
    ap.add_argument("--steady", action="store_true", help="also each seed without the wander (its cell)")
    ap.add_argument("--work", type=Path, default=None, help="work folder (default: a temporary one)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for seed in args.seeds:
            runs = [(args.swing, args.cell)] + ([(0.0, True)] if args.steady else [])
            for swing, cell in runs:
                result = run(seed, swing, tuple(args.periods), minutes=args.minutes, cell=cell, work=work)
                print(json.dumps(result), flush=True)

if __name__ == "__main__":
    main()
