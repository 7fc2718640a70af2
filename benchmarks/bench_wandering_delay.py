"""Benchmark: sync's varying reaction delay on simulated demonstrators whose delay wanders (issue #26 item 1).

Per seed, the two training courses (A trains, B tests) are simulated with the delay wandering ``--swing`` either
side of 0.28 s (slow and faster sinusoids, ``--periods``), ingested, synced with the delay estimated and built
into a dataset, exactly as ``tests/dataset/test_alignment_varying.py`` does. Reported per seed and session, from
the dataset's ``info.json``: the choice (steady or varying) and its sign-test z, the path's RMS error against the
simulator's truth at its knots, the share of knots whose band holds the truth and the band's mean width; the
truth test (the simulator's true function on the dataset's rows against the demonstrator's noise) per split; and
with ``--cell`` one small cell (SubSamp16 x Ridge, 2 trials) scored on the test course along its own path and
with the training courses' steady delay. ``--steady`` runs each seed once more without the wander, for the same
cell's test RMSE on a steady demonstrator.

    .venv/bin/python benchmarks/bench_wandering_delay.py --seeds 1 2 3 5 7 --swing 0.1 --cell
    .venv/bin/python benchmarks/bench_wandering_delay.py --seeds 1 2 3 5 7 --swing 0.08
    .venv/bin/python benchmarks/bench_wandering_delay.py --seeds 1 3 --swing 0.1 --periods 20 6
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import yaml

from ladpipe import ingest, sim
from ladpipe.dataset import build_dataset, load_dataset
from ladpipe.learn.cell import evaluate_cell
from ladpipe.learn.config import SweepParams
from ladpipe.protocol import PIPELINES_DIR, load_protocol
from ladpipe.sim.config import DemonstratorConfig, SimConfig
from ladpipe.sync import sync_all

SESSIONS = ["train-A", "train-B"]


def _pipeline(root: Path, seed: int, swing: float, periods: tuple[float, float], minutes: float) -> Path:
    base = SimConfig()
    demo = dataclasses.replace(
        base.demonstrator, delay=0.28, delay_swing=swing, delay_slow_period=periods[0], delay_fast_period=periods[1]
    )
    manifest = sim.simulate_experiment(
        root / "raw", minutes=minutes, seed=seed, plots=False, sessions=SESSIONS,
        config=dataclasses.replace(base, demonstrator=demo),
    )
    ingest.ingest_inputs([manifest], root / "ingested", strict=True, msg_dirs=[], progress=False)
    doc = yaml.safe_load((PIPELINES_DIR / "generalisation-2019.yaml").read_text())
    doc["split"] = {"key": "course", "train": ["A"], "test": ["B"], "exclude_roles": ["practice"]}
    (root / "proto.yaml").write_text(yaml.safe_dump(doc))
    protocol = load_protocol(root / "proto.yaml")
    sync_all(root / "ingested", root / "synced", protocol)
    return build_dataset(root / "synced", root / "dataset", protocol, help_weight=2.0)


def _truth_ratio(dataset: Path, info: dict[str, Any], split: str) -> float:
    """RMSE of the simulator's true function on the split's rows against their target."""
    df = pl.read_parquet(dataset / info["data_file"]).filter(pl.col("split") == split)
    f = sim.demonstrator_function(
        np.stack(df["scan"].to_numpy()), df["gaze_yaw"].to_numpy(), df["user_ang"].to_numpy(), DemonstratorConfig()
    )
    return float(np.sqrt(np.mean((f - df["assist_ang"].to_numpy()) ** 2)))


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
    dataset = _pipeline(root, seed, swing, periods, minutes)
    info = json.loads((dataset / "info.json").read_text())
    noise = yaml.safe_load((root / "raw" / "sessions.yaml").read_text())["sessions"][0]["sim"]["noise_std"]
    varying = info["alignment"]["demonstrators"]["D1"]["varying"]
    out: dict[str, Any] = {
        "seed": seed, "swing_s": swing, "periods_s": list(periods), "chosen": varying["chosen"], "z": varying["z"],
        "steady_delay_ms": info["alignment"]["demonstrators"]["D1"]["delay_ms"], "sessions": {},
        "truth_over_noise": {s: round(_truth_ratio(dataset, info, s) / noise, 3) for s in ("train", "test")},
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
