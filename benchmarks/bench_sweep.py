"""Benchmark the sweep: the full 154-cell grid within 30 minutes on 2 cores, and the budget check.

Builds the default simulated dataset once (``ladpipe simulate/ingest/sync/dataset`` into ``--work``), runs the grid
with the ``sweep:`` budget of ``params.yaml`` (the same for every cell), then reruns the selected cell (lowest CV
RMSE) and the baseline cell with ten times the budget and reports how far the 1x RMSE is from the 10x RMSE
(target: within 2 %).

    .venv/bin/python benchmarks/bench_sweep.py            # full grid (10.9 min on a quiet 2-core machine)
    .venv/bin/python benchmarks/bench_sweep.py --quick    # 4 reducers x 4 models, 3-minute data
    .venv/bin/python benchmarks/bench_sweep.py --dataset data/dataset   # an existing dataset
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ladpipe.dataset import load_dataset  # noqa: E402
from ladpipe.learn.cell import cell_name  # noqa: E402
from ladpipe.learn.config import sweep_params  # noqa: E402
from ladpipe.learn.models import GRID_MODELS  # noqa: E402
from ladpipe.learn.registry import REDUCERS  # noqa: E402
from ladpipe.learn.sweep import sweep_dataset  # noqa: E402
from ladpipe.params import load_params  # noqa: E402

QUICK_REDUCERS = ["FullScan", "SubSamp16", "PCA90", "Autoenc16"]
QUICK_MODELS = ["LR", "Ridge", "GP-SE", "GradBoost"]
TARGET_S = 30 * 60


def _ladpipe(*args: str) -> None:
    cmd = [str(ROOT / ".venv" / "bin" / "ladpipe"), *args]
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def build_dataset(work: Path, minutes: float) -> Path:
    """The default simulated dataset (reused when already built for these minutes)."""
    ds = work / f"dataset-{minutes:g}min"
    if (ds / "info.json").exists():
        return ds
    raw, ing, syn = work / "raw", work / "ingested", work / "synced"
    for p in (raw, ing, syn):
        shutil.rmtree(p, ignore_errors=True)
    _ladpipe("simulate", str(raw), "--minutes", str(minutes), "--no-plots")
    _ladpipe("ingest", str(raw / "sessions.yaml"), "--out", str(ing), "--no-progress")
    _ladpipe("sync", "--ingested", str(ing), "--out", str(syn))
    _ladpipe("dataset", "--synced", str(syn), "--out", str(ds), "--help-weight", "2")
    return ds


def _rmse(out: Path, cell: str) -> float | None:
    doc = json.loads((out / "cells" / f"{cell}.json").read_text())
    value = (doc.get("metrics") or {}).get("test_rmse")
    return float(value) if value is not None else None


PHASES = ("tune", "fit", "evaluate", "loco")


def profile(out: Path, reducers: list[str], models: list[str]) -> dict[str, dict[str, float]]:
    """Where the grid's CPU time went: per model and per reducer, CPU seconds by phase (cell records' cpu_seconds:
    tuning, the final fit, test scoring, the leave-one-course-out refits), summed over the cells that ran."""
    table: dict[str, dict[str, float]] = {}
    for r in reducers:
        for m in models:
            doc = json.loads((out / "cells" / f"{cell_name(r, m)}.json").read_text())
            cpu = doc.get("cpu_seconds") or {}
            for key in (f"model {m}", f"reducer {r}"):
                row = table.setdefault(key, {"cells": 0.0, **dict.fromkeys(PHASES, 0.0), "total": 0.0})
                row["cells"] += 1
                for p in (*PHASES, "total"):
                    row[p] += float(cpu.get(p) or 0.0)
    return table


def print_profile(table: dict[str, dict[str, float]]) -> None:
    grand = sum(v["total"] for k, v in table.items() if k.startswith("model "))
    print(f"\nCPU seconds by phase (sum over cells; {grand:.0f} s in all):")
    print(f"{'':<24}{'cells':>6}" + "".join(f"{p:>10}" for p in (*PHASES, "total")) + f"{'share':>8}")
    for key, v in sorted(table.items(), key=lambda kv: (kv[0].split()[0], -kv[1]["total"])):
        print(f"{key:<24}{v['cells']:>6.0f}" + "".join(f"{v[p]:>10.1f}" for p in (*PHASES, "total"))
              + f"{100 * v['total'] / grand if grand else 0:>7.1f}%")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a few cells on 3-minute sessions")
    ap.add_argument("--dataset", type=Path, help="use this dataset folder instead of simulating one")
    ap.add_argument("--work", type=Path, default=Path("/tmp/ladpipe-bench-sweep"), help="scratch folder")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--factor", type=float, default=10.0, help="budget multiplier of the check")
    ap.add_argument("--fresh", action="store_true", help="ignore cached cells (time the whole grid)")
    ap.add_argument("--reducers", help="comma-separated reducers instead of the grid's (e.g. a profile's sample)")
    ap.add_argument("--models", help="comma-separated models instead of the grid's")
    ap.add_argument("--no-check", action="store_true", help="skip the 10x budget check")
    args = ap.parse_args()

    ds_dir = args.dataset or build_dataset(args.work, 3.0 if args.quick else 10.0)
    dataset = load_dataset(ds_dir)
    params = sweep_params(load_params(ROOT / "params.yaml"))
    reducers = args.reducers.split(",") if args.reducers else QUICK_REDUCERS if args.quick else list(REDUCERS)
    models = args.models.split(",") if args.models else QUICK_MODELS if args.quick else list(GRID_MODELS)
    out = args.work / ("sweep-quick" if args.quick else "sweep")
    if args.fresh:
        shutil.rmtree(out, ignore_errors=True)
    print(f"dataset {ds_dir}: {int(dataset.train_mask.sum())} train rows, {int(dataset.test_mask.sum())} test rows, "
          f"{dataset.X.shape[1]} features; {len(reducers)} x {len(models)} cells, jobs={args.jobs}")
    print(f"budget per cell: {params.trials} trials, {params.seconds:g} s tuning, {params.trial_seconds:g} s per "
          f"trial (time caps: safety nets), tuning on <= {params.tune_max_train} rows per fold, folds={params.folds}")
    t0 = time.perf_counter()
    sweep_dataset(dataset, out, params, reducers, models, jobs=args.jobs)
    grid_s = time.perf_counter() - t0
    metrics = json.loads((out / "metrics.json").read_text())
    meta = json.loads((out / "table.json").read_text())["meta"]

    checks = {}
    big = params.scaled(args.factor)
    for role in ("selected", "baseline"):
        cell = metrics.get(role)
        if not cell or args.no_check:
            continue
        big_out = args.work / f"sweep-x{args.factor:g}"
        sweep_dataset(dataset, big_out, big, [cell["reducer"]], [cell["model"]], jobs=1, progress=False)
        name = cell_name(cell["reducer"], cell["model"])
        small, large = _rmse(out, name), _rmse(big_out, name)
        gap = (small - large) / large if small is not None and large else None
        checks[role] = {"cell": name, "rmse_1x": small, f"rmse_{args.factor:g}x": large, "gap": gap,
                        "within_2pct": gap is not None and gap <= 0.02}

    cpu_profile = profile(out, reducers, models)
    report = {
        "cpu_profile": cpu_profile,
        "dataset": str(ds_dir), "cells": len(reducers) * len(models), "cells_ran": meta["ran_this_time"],
        "grid_seconds": grid_s, "target_seconds": TARGET_S if not args.quick else None,
        "time_ratio_to_target": grid_s / TARGET_S, "budget": params.budget_key(), "metrics": metrics,
        "budget_check": checks,
        # cells whose time cap bound: their results depend on timing (the goal is none)
        "time_capped": [r["cell"] for r in json.loads((out / "table.json").read_text())["rows"]
                        if r.get("time_capped")],
    }
    (args.work / ("bench-quick.json" if args.quick else "bench.json")).write_text(json.dumps(report, indent=2))
    ran = meta["ran_this_time"]
    print(f"\ngrid: {ran} cells run in {grid_s / 60:.1f} min ({grid_s / TARGET_S:.2f} x the 30-min target; "
          f"{grid_s / max(ran, 1):.1f} s per cell)")
    for role, c in checks.items():
        print(f"{role:>8}: {c['cell']}: 1x {c['rmse_1x']}, {args.factor:g}x {c[f'rmse_{args.factor:g}x']}, "
              f"1x worse by {100 * (c['gap'] or 0):.2f} % -> {'ok' if c['within_2pct'] else 'FAIL'}")
    print(f"selected {metrics.get('selected')} ({metrics.get('chosen_by')}); hindsight best on the test course "
          f"{metrics.get('hindsight_best')}; floor {metrics.get('floor_rmse')} ({metrics.get('floor_kind')})")
    print_profile(cpu_profile)
    capped = report["time_capped"]
    print(f"time caps bound in {len(capped)} cells"
          + (f" (their results depend on timing): {', '.join(capped)}" if capped else ": every result is reproducible"))


if __name__ == "__main__":
    main()
