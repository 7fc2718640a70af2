"""Tuning cost of single cells, with and without the kernel-SVR trick, on one dataset (same run, same rows).

For each named cell, runs the sweep's tuning (``ladpipe.learn.cell.tune_cell``, one BLAS thread) twice: with the
kernel SVRs' tuning fits taking their kernel from the fold's cached inner products (``ModelSpec.kernel_svr``, the
default) and with libsvm computing the kernel itself (the baseline), interleaved ``--repeats`` times; reports the
minimum CPU seconds of each, their ratio, and whether both chose the same point with the same CV RMSE.

    .venv/bin/python benchmarks/bench_tuning.py --dataset data/dataset
    .venv/bin/python benchmarks/bench_tuning.py --dataset data/dataset --cells FullScan__SVR-Gauss --repeats 3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ladpipe.dataset import load_dataset  # noqa: E402
from ladpipe.learn import models  # noqa: E402
from ladpipe.learn.cell import tune_cell  # noqa: E402
from ladpipe.learn.config import sweep_params  # noqa: E402
from ladpipe.learn.threads import single_thread  # noqa: E402
from ladpipe.params import load_params  # noqa: E402

DEFAULT_CELLS = "FullScan__SVR-Gauss,FullScan__SVR-Poly,SubSamp16__SVR-Gauss,SubSamp16__SVR-Poly"


def _tune(train: object, reducer: str, model: str, params: object, gram: bool) -> tuple[float, dict[str, object]]:
    spec = models.MODELS[model]
    models.MODELS[model] = dataclasses.replace(spec, kernel_svr=gram)
    try:
        t0 = time.process_time()
        with single_thread():
            result = tune_cell(train, reducer, model, params)  # type: ignore[arg-type]
        return time.process_time() - t0, {"params": result.params, "cv_rmse": result.cv_rmse}
    finally:
        models.MODELS[model] = spec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--cells", default=DEFAULT_CELLS, help="comma-separated REDUCER__MODEL names")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    dataset = load_dataset(args.dataset)
    train = dataset.subset(dataset.train_mask)
    params = sweep_params(load_params(ROOT / "params.yaml"))
    out: dict[str, object] = {"dataset": str(args.dataset), "n_folds": params.n_folds, "trials": params.trials}
    total = {"gram": 0.0, "native": 0.0}
    for cell in args.cells.split(","):
        reducer, model = cell.split("__")
        runs: dict[str, list[float]] = {"gram": [], "native": []}
        chosen: dict[str, dict[str, object]] = {}
        for _ in range(args.repeats):
            for mode in ("native", "gram"):
                cpu, res = _tune(train, reducer, model, params, mode == "gram")
                runs[mode].append(cpu)
                chosen[mode] = res
        best = {k: min(v) for k, v in runs.items()}
        total["gram"] += best["gram"]
        total["native"] += best["native"]
        same = chosen["gram"]["params"] == chosen["native"]["params"]
        d_rmse = abs(float(chosen["gram"]["cv_rmse"]) - float(chosen["native"]["cv_rmse"]))  # type: ignore[arg-type]
        out[cell] = {"cpu_s": best, "ratio_native_over_gram": best["native"] / best["gram"], "same_point": same,
                     "cv_rmse_abs_diff": d_rmse}
        print(f"{cell:28s} native {best['native']:6.1f} s  gram {best['gram']:6.1f} s  "
              f"{best['native'] / best['gram']:4.2f}x  same point {same}  |dCV| {d_rmse:.2e}", flush=True)
    out["total"] = {**total, "ratio_native_over_gram": total["native"] / total["gram"]}
    print(f"{'all':28s} native {total['native']:6.1f} s  gram {total['gram']:6.1f} s  "
          f"{total['native'] / total['gram']:4.2f}x")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
