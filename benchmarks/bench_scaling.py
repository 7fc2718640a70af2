"""Cost as the data grows: the full Table I grid at 10, 30 and 100 minutes of driving per training course.

For each size, builds the default simulated dataset (``ladpipe simulate --minutes M``, ingest, sync, dataset; reused
when already built under ``--work``), then runs the full 154-cell sweep (``ladpipe sweep`` with params.yaml's
``sweep:`` budget, reducers and models null) in a child process and records its wall time, its CPU seconds, the
peak resident memory of its whole process tree (sampled every 0.2 s: the sweep and its workers together), the
selected cell (lowest CV RMSE on the training courses) and its test RMSE against the dataset's floor, and what
the row caps cost (``metrics.json`` ``cap_cost``: each capped model's best cell as shipped against an exact refit
on more rows). ``--gp-fit capped`` runs the GPs' final fits as before #26 (``sweep.gp_condition_all`` false, 2,000
rows, the marginal likelihood stopped at the tuning fits' cap), so both fits stand in one table. Writes
``scaling.json``, ``scaling.md`` (the table) and ``scaling.png`` (the picture) under ``--work``.

    .venv/bin/python benchmarks/bench_scaling.py                       # 10, 30, 100 minutes per course
    .venv/bin/python benchmarks/bench_scaling.py --minutes 10,30 --gp-fit capped   # the same, GPs on the cap only
    .venv/bin/python benchmarks/bench_scaling.py --minutes 10,30 --build-only
    .venv/bin/python benchmarks/bench_scaling.py --minutes 100 --executor dask   # a local 2-worker cluster

Target (issue 26): 100 minutes per course, the full grid within 30 minutes on 2 cores, the selected cell within
1.10x the floor (``--executor dask`` runs the same grid on a local Dask cluster of 2 single-threaded workers through
the sweep's executor; its table must equal the local one's).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import psutil

ROOT = Path(__file__).resolve().parents[1]
LADPIPE = str(Path(sys.executable).parent / "ladpipe")  # the console script of the Python running this
TARGET_100_S = 30 * 60
TARGET_100_FLOOR = 1.10


#: ``--gp-fit`` choices and how the table names them (runs from before the option are ``capped``).
_GP_FITS = {"all": "every row via inducing points", "capped": "2,000 rows (before #26)"}


def _run_key(r: dict[str, Any]) -> tuple[float, str, str]:
    return r["minutes"], r["executor"], r.get("gp_fit", "capped")


def _run(*args: str) -> None:
    print("$", " ".join(args), flush=True)
    subprocess.run(args, check=True, cwd=ROOT)


def build_dataset(work: Path, minutes: float) -> tuple[Path, dict[str, float]]:
    """The default simulated dataset with ``minutes`` per training session, and each stage's wall seconds."""
    base = work / f"{minutes:g}min"
    ds = base / "dataset"
    times_path = base / "build_seconds.json"
    if (ds / "info.json").exists() and times_path.exists():
        return ds, json.loads(times_path.read_text())
    shutil.rmtree(base, ignore_errors=True)
    base.mkdir(parents=True)
    raw, ing, syn = base / "raw", base / "ingested", base / "synced"
    stages = {
        "simulate": [LADPIPE, "simulate", str(raw), "--minutes", str(minutes), "--no-plots"],
        "ingest": [LADPIPE, "ingest", str(raw / "sessions.yaml"), "--out", str(ing), "--no-progress"],
        "sync": [LADPIPE, "sync", "--ingested", str(ing), "--out", str(syn)],
        "dataset": [LADPIPE, "dataset", "--synced", str(syn), "--out", str(ds), "--help-weight", "2"],
    }
    times: dict[str, float] = {}
    for name, cmd in stages.items():
        t0 = time.perf_counter()
        _run(*cmd)
        times[name] = time.perf_counter() - t0
    times_path.write_text(json.dumps(times, indent=2))
    return ds, times


class TreeMemory:
    """Peak summed RSS of a process and its descendants, sampled in a thread."""

    def __init__(self, pid: int, every: float = 0.2) -> None:
        self.root = psutil.Process(pid)
        self.every = every
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self._stop.is_set():
            total = 0
            try:
                procs = [self.root, *self.root.children(recursive=True)]
            except psutil.NoSuchProcess:
                break
            for p in procs:
                try:
                    total += p.memory_info().rss
                except psutil.NoSuchProcess:
                    continue
            self.peak = max(self.peak, total)
            self._stop.wait(self.every)

    def __enter__(self) -> TreeMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _params_file(work: Path, executor: str, scheduler: str | None, gp_fit: str) -> Path:
    """params.yaml with the full grid (reducers and models null), the chosen executor and GP final fit."""
    import yaml

    doc = yaml.safe_load((ROOT / "params.yaml").read_text())
    doc["sweep"]["reducers"] = None
    doc["sweep"]["models"] = None
    if gp_fit == "capped":  # the GPs' final fit before #26: hyper-parameters and posterior on 2,000 rows, the
        # marginal likelihood stopped at the tuning fits' cap
        doc["sweep"]["gp_condition_all"] = False
        doc["sweep"]["gp_final_evals"] = 1.0
        doc["sweep"]["fit_max_train"] = {**(doc["sweep"].get("fit_max_train") or {}),
                                         **dict.fromkeys(("GP-SE", "GP-Matern32", "GP-Matern32-ARD"), 2000)}
    doc["cluster"] = {"executor": executor, "scheduler": scheduler}
    path = work / f"params-{executor}-{gp_fit}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def run_sweep(ds: Path, out: Path, params: Path, jobs: int) -> dict[str, Any]:
    """One fresh full-grid sweep in a child process: wall, CPU (the tree's, from the kernel) and peak memory."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [LADPIPE, "sweep", "--dataset", str(ds), "--out", str(out), "--params", str(params), "--jobs", str(jobs)]
    print("$", " ".join(cmd), flush=True)
    before = psutil.Process().cpu_times()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT)
    with TreeMemory(proc.pid) as mem:
        rc = proc.wait()
    wall = time.perf_counter() - t0
    after = psutil.Process().cpu_times()
    if rc != 0:
        raise SystemExit(f"error: {out}: the sweep exited with {rc}")
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    metrics = json.loads((out / "metrics.json").read_text())
    meta = json.loads((out / "table.json").read_text())["meta"]
    return {"wall_s": wall, "cpu_s": cpu, "peak_rss_mib": mem.peak / 2**20, "metrics": metrics,
            "n_train": meta["n_train"], "row_caps": meta["row_caps"], "cells": metrics["cells"],
            "cells_ok": metrics["cells_ok"]}


def _dask_cluster() -> tuple[Any, str]:
    from dask.distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    return cluster, str(cluster.scheduler_address)


def _same_tables(a: Path, b: Path) -> bool:
    """Whether two sweeps' tables hold the same results (timings excluded)."""
    drop = {"seconds_total", "tune_seconds_used"}

    def rows(p: Path) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in drop}
                for r in json.loads((p / "table.json").read_text())["rows"]]
    return rows(a) == rows(b)


def write_outputs(work: Path, new: list[dict[str, Any]]) -> None:
    """scaling.json, scaling.md (the table) and scaling.png (sweep time, peak memory and RMSE against minutes);
    earlier runs' sizes stay in them unless measured again (same minutes, executor and GP fit)."""
    path = work / "scaling.json"
    old = json.loads(path.read_text()) if path.exists() else []
    fresh = {_run_key(r) for r in new}
    results = sorted([r for r in old if _run_key(r) not in fresh] + new,
                     key=lambda r: (r["executor"], r.get("gp_fit", "capped"), r["minutes"]))
    path.write_text(json.dumps(results, indent=2) + "\n")
    lines = ["| minutes per course | executor | GP final fit | training rows | sweep wall (min) | sweep CPU (min) | "
             "peak RSS (MiB) | selected cell | test RMSE | x floor | cap cost (selected) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        m = r["metrics"]
        sel = m.get("selected") or {}
        cap = (m.get("cap_cost") or {}).get(sel.get("model") or "", {})
        via = cap.get("inducing", cap.get("rows_capped"))
        shipped = (f"on {cap.get('rows_conditioned')} rows via {via}" if cap.get("sparse")
                   else f"at {cap.get('rows_capped')} rows")
        cap_txt = (f"{cap['test_rmse_capped']:.4f} {shipped} vs {cap['test_rmse_more']:.4f} exact on "
                   f"{cap['rows_more']}" if cap else "not capped")
        over = sel.get("test_over_floor")
        lines.append(f"| {r['minutes']:g} | {r['executor']} | {_GP_FITS[r.get('gp_fit', 'capped')]} | "
                     f"{r['n_train']} | {r['wall_s'] / 60:.1f} | "
                     f"{r['cpu_s'] / 60:.1f} | "
                     f"{r['peak_rss_mib']:.0f} | {sel.get('cell')} | {sel.get('test_rmse', float('nan')):.4f} | "
                     f"{over if over is None else f'{over:.2f}x'} | {cap_txt} |")
    (work / "scaling.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = [r for r in results if r["executor"] == "local" and r.get("gp_fit", "capped") == "all"] or results
    minutes = [r["minutes"] for r in results]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), constrained_layout=True)
    axes[0].plot(minutes, [r["wall_s"] / 60 for r in results], "o-", label="wall")
    axes[0].plot(minutes, [r["cpu_s"] / 60 for r in results], "s--", label="CPU (all processes)")
    axes[0].axhline(TARGET_100_S / 60, color="grey", lw=0.8, ls=":",
                    label=f"{TARGET_100_S / 60:.0f}-min target (100 min/course)")
    axes[0].set(xlabel="driving per training course (min)", ylabel="full-grid sweep (min)", xscale="log")
    axes[0].legend(fontsize=7)
    axes[1].plot(minutes, [r["peak_rss_mib"] for r in results], "o-")
    axes[1].set(xlabel="driving per training course (min)", ylabel="peak RSS of the sweep's processes (MiB)",
                xscale="log")
    sel = [r["metrics"].get("selected") or {} for r in results]
    axes[2].plot(minutes, [s.get("test_rmse") for s in sel], "o-", label="selected cell, test RMSE")
    more = [((r["metrics"].get("cap_cost") or {}).get(s.get("model") or "") or {}) for r, s in zip(results, sel,
                                                                                             strict=True)]
    if all(m.get("test_rmse_more") is not None for m in more):
        axes[2].plot(minutes, [m["test_rmse_more"] for m in more], "s--",
                     label="same cell refit on more rows (cap cost)")
    axes[2].plot(minutes, [r["metrics"].get("floor_rmse") for r in results], "k:", label="floor (truth on test rows)")
    axes[2].set(xlabel="driving per training course (min)", ylabel="RMSE (rad/s)", xscale="log")
    axes[2].legend(fontsize=7)
    for ax in axes:
        ax.set_xticks(minutes, [f"{m:g}" for m in minutes])
        ax.minorticks_off()
    fig.suptitle("ladpipe sweep, 14 reducers x 11 models, 2 cores")
    fig.savefig(work / "scaling.png", dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", default="10,30,100", help="comma-separated minutes per training session")
    ap.add_argument("--work", type=Path, default=Path("/tmp/ladpipe-bench-scaling"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--executor", choices=("local", "dask"), default="local")
    ap.add_argument("--gp-fit", choices=tuple(_GP_FITS), default="all",
                    help="all: GPs condition on every row through their capped rows (default); capped: as before #26")
    ap.add_argument("--build-only", action="store_true", help="only build the datasets")
    ap.add_argument("--plot-only", action="store_true", help="redraw the table and picture from scaling.json")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    if args.plot_only:
        write_outputs(args.work, [])
        return
    sizes = [float(m) for m in args.minutes.split(",")]
    built = {m: build_dataset(args.work, m) for m in sizes}
    if args.build_only:
        print(json.dumps({f"{m:g}": t for m, (_, t) in built.items()}, indent=2))
        return
    cluster, scheduler = _dask_cluster() if args.executor == "dask" else (None, None)
    try:
        params = _params_file(args.work, args.executor, scheduler, args.gp_fit)
        results = []
        for m in sizes:
            ds, build = built[m]
            suffix = "" if args.gp_fit == "all" else f"-{args.gp_fit}"
            out = args.work / f"{m:g}min" / f"sweep-{args.executor}{suffix}"
            res = {"minutes": m, "executor": args.executor, "gp_fit": args.gp_fit, "build_seconds": build,
                   "load_before": list(psutil.getloadavg()), **run_sweep(ds, out, params, args.jobs)}
            res["load_after"] = list(psutil.getloadavg())
            local = args.work / f"{m:g}min" / f"sweep-local{suffix}"
            if args.executor == "dask" and (local / "table.json").exists():
                res["same_table_as_local"] = _same_tables(out, local)
            results.append(res)
            print(f"{m:g} min/course: {res['n_train']} rows, sweep {res['wall_s'] / 60:.1f} min wall, "
                  f"{res['cpu_s'] / 60:.1f} min CPU, peak {res['peak_rss_mib']:.0f} MiB", flush=True)
            write_outputs(args.work, results)
    finally:
        if cluster is not None:
            cluster.close()
    big = [r for r in results if r["minutes"] >= 100]
    for r in big:
        over = (r["metrics"].get("selected") or {}).get("test_over_floor") or float("inf")
        print(f"100 min/course target: {r['wall_s'] / 60:.1f} min of {TARGET_100_S / 60:.0f} -> "
              f"{'ok' if r['wall_s'] <= TARGET_100_S else 'MISSED'}; selected {over:.2f}x the floor of "
              f"{TARGET_100_FLOOR:.2f}x -> {'ok' if over <= TARGET_100_FLOOR else 'MISSED'}")


if __name__ == "__main__":
    main()
