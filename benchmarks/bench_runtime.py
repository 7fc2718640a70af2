"""Runtime latency: one tick of Autoenc16 + GP Matern 3/2 (about 3,000 training samples), quiet and under load.

Measures, in one run: load + verify of the artifact; per-tick latency of ``AssistPolicy.predict`` from raw
observations (scan merge + inversion + features + model) with the GP's standard deviation as the runtime
computes it (float64 ``L^-1`` cut into 128-row blocks at load: ``ladpipe.runtime.ops.STD_BLOCK_ROWS``), with
the artifact's own 512-row blocks (the form before: the baseline of the std), with ``L^-1`` in float32 (the
trick that halves the memory a tick streams, measured to show why it is not used), with BLAS at a thread per
core (the baseline of the one-thread pin), and without the std; and
the in-memory scikit-learn pipeline's ``predict`` (with and without ``return_std``) on one feature row. Each
variant's std is compared with the 512-row float64 one on every probe tick, and each tick's command and
fallback reason too (the std drives no fallback in ``ladpipe.runtime.policy``, so they must be equal).

``--stress`` measures the ticks again while two busy processes (pure-Python loops, as ROS drivers and a
planner keep a chair's cores busy) compete for the cores, and reports quiet and stressed p50/p99 and their
ratios. ``--artifact DIR --dataset DIR`` also compares the std variants of a trained artifact on the
dataset's test rows (the test course). Targets: p99 <= 2 ms per tick with the std on a quiet core, <= 10 ms
stressed; load + verify < 1 s.

    .venv/bin/python benchmarks/bench_runtime.py [--quick] [--stress] [--artifact DIR --dataset DIR] [--json OUT]

``ladpipe.runtime`` is imported first, so it pins numpy's BLAS to one thread as it does on the chair.
"""

from __future__ import annotations

# isort: off
import ladpipe.runtime  # noqa: F401  first: it pins numpy's BLAS threads before numpy loads

# isort: on

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ladpipe.runtime import ops
from ladpipe.runtime.policy import load_arrays

#: The competing processes of ``--stress``: each spins one core in pure Python until it is stopped.
BUSY = "while True: pass"


def _percentiles(ns: list[int]) -> dict[str, float]:
    ms = np.asarray(ns, dtype=np.float64) / 1e6
    return {
        "p50": float(np.percentile(ms, 50)),
        "p90": float(np.percentile(ms, 90)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
    }


def _time(fn: Callable[[], Any], reps: int) -> list[int]:
    for _ in range(min(20, reps)):
        fn()
    out = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        fn()
        out.append(time.perf_counter_ns() - t0)
    return out


@contextmanager
def _busy(n: int) -> Iterator[list[int]]:
    """``n`` busy processes for the duration of the block (stopped by their own pids)."""
    procs = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(n)]
    try:
        time.sleep(0.5)  # let them reach their loops
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=10)


def _std_variant(policy: Any, dtype: type[np.floating[Any]], rows: int | None) -> Any:
    """A copy of ``policy`` whose GP heads hold ``L^-1`` in ``dtype`` and ``rows``-row blocks (``None``: the
    artifact's own blocks), read again from the artifact's files."""
    variant = copy.copy(policy)
    heads = []
    for spec, head in zip(policy.manifest["pipeline"]["heads"], policy.program.heads, strict=True):
        if not (isinstance(head, ops.GaussianProcess) and head.has_std):
            heads.append(head)
            continue
        arrays = load_arrays(policy.path / spec["file"])
        stored = [arrays[f"linv_{i:03d}"] for i in range(int(spec["std_blocks"]))]
        gp = copy.copy(head)
        gp.blocks = ops.std_blocks(stored, head.X_train.shape[0], dtype, rows or stored[0].shape[0])
        heads.append(gp)
    variant.program = ops.Program(policy.program.steps, tuple(heads), policy.program.n_in, policy.program.n_out)
    return variant


def _std_agreement(fast: Any, exact: Any, X: np.ndarray) -> dict[str, Any]:
    """The runtime's std against float64 on feature rows ``X``, one tick (one row) at a time."""
    got = np.vstack([fast.predict_features(x[None, :])[1] for x in X])
    ref = np.vstack([exact.predict_features(x[None, :])[1] for x in X])
    rel = np.abs(got - ref) / ref
    return {
        "rows": len(X),
        "std_range": [float(ref.min()), float(ref.max())],
        "max_rel_diff": float(rel.max()),
        "median_rel_diff": float(np.median(rel)),
        "max_abs_diff": float(np.abs(got - ref).max()),
    }


def _blas_threads() -> list[dict[str, Any]]:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    return [
        {"api": i.get("internal_api"), "threads": i.get("num_threads"), "library": Path(i["filepath"]).name}
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    ]


def _test_course(artifact: Path, dataset: Path) -> dict[str, Any]:
    """The std variants of a trained artifact against the 512-row float64 one on the dataset's test rows."""
    import polars as pl

    from ladpipe.runtime import AssistPolicy
    from ladpipe.runtime.features import feature_matrix

    policy = AssistPolicy.load(artifact)
    info = json.loads((dataset / "info.json").read_text())
    test = pl.read_parquet(dataset / info["data_file"]).filter(pl.col("split") == "test")
    scan = np.stack(test["scan"].to_numpy()) if policy.spec.scan else None
    X = feature_matrix(scan, {n: test[n].to_numpy() for n in policy.spec.scalars}, policy.spec)
    exact = _std_variant(policy, np.float64, None)
    return {
        "artifact": str(artifact),
        "runtime": _std_agreement(policy, exact, X),
        "float32": _std_agreement(_std_variant(policy, np.float32, ops.STD_BLOCK_ROWS), exact, X),
    }


def _ticks(policies: dict[str, Any], tick: Callable[[Any], Callable[[], Any]], reps: int) -> dict[str, Any]:
    """Each policy's tick percentiles, then the runtime's tick with BLAS at a thread per core (the default
    before the runtime pinned it: the baseline of the pin)."""
    from threadpoolctl import threadpool_limits

    out = {name: _percentiles(_time(tick(p), reps)) for name, p in policies.items()}
    with threadpool_limits(limits=os.cpu_count() or 1, user_api="blas"):
        out["with_std_blas_per_core"] = _percentiles(_time(tick(policies["with_std"]), reps))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1,000 samples and fewer ticks (a smoke run)")
    parser.add_argument("--stress", action="store_true", help="also measure with two competing busy processes")
    parser.add_argument("--artifact", type=Path, help="a trained artifact to compare the std on --dataset's test rows")
    parser.add_argument("--dataset", type=Path, help="the dataset that --artifact was trained on")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    if (args.artifact is None) != (args.dataset is None):
        parser.error("--artifact and --dataset go together")
    n_train = 1000 if args.quick else 3000
    reps = 300 if args.quick else 2000

    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    from ladpipe.artifacts.example import example_meta, example_problem
    from ladpipe.artifacts.export import export_policy
    from ladpipe.learn.autoencoder import Autoencoder
    from ladpipe.learn.gp import GaussianProcess
    from ladpipe.runtime import AssistPolicy, Command, Gaze, Observation, Scan

    problem = example_problem(n_train + 200, seed=0)
    X, y = problem["X"], problem["y"][:, 0]
    t0 = time.perf_counter()
    pipe = Pipeline(
        [
            ("reduce", Autoencoder(n_components=16, hidden=(64,), n_scan=360, epochs=5, random_state=0)),
            ("scale", StandardScaler()),
            ("model", GaussianProcess(kernel="matern32", n_restarts=0, max_iter=15, random_state=0)),
        ]
    ).fit(X[:n_train], y[:n_train])
    fit_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        out = export_policy(
            pipe,
            Path(tmp) / "assist-policy",
            meta=example_meta("Autoenc16", "GP-Matern32", n_train),
            probe=X[n_train : n_train + 32],
        )
        size = sum(p.stat().st_size for p in out.iterdir())
        load_ns = _time(lambda: AssistPolicy.load(out, allow_unsigned=True), 5 if args.quick else 10)
        policy = AssistPolicy.load(out, allow_unsigned=True)
        policies = {
            "with_std": policy,
            "with_std_512rows": _std_variant(policy, np.float64, None),
            "with_std_float32": _std_variant(policy, np.float32, ops.STD_BLOCK_ROWS),
            "mean_only": AssistPolicy.load(out, allow_unsigned=True, with_std=False),
        }

    T = 10**10
    obs = [
        Observation(
            scans=[Scan(r[i], T) for r in problem["ranges"]],
            gaze=Gaze(float(problem["gaze"][i]), True, 0.9, T),
            user=Command(0.3, float(problem["user_ang"][i]), T),
            t_ns=T,
        )
        for i in range(n_train, n_train + 200)
    ]
    it = iter(range(10**9))

    def tick(p: Any) -> Callable[[], Any]:
        return lambda: p.predict(obs[next(it) % len(obs)])

    before = policies["with_std_512rows"]
    exact = [before.predict(o) for o in obs]

    def same_commands(p: Any) -> bool:
        return all(
            (a.linear, a.angular, a.fallback) == (b.linear, b.angular, b.fallback)
            for a, b in zip((p.predict(o) for o in obs), exact, strict=True)
        )
    x1 = X[n_train : n_train + 1]
    results: dict[str, Any] = {
        "n_train": n_train,
        "fit_s": fit_s,
        "artifact_mb": size / 2**20,
        "blas_threads": _blas_threads(),
        "load_verify_ms": _percentiles(load_ns),
        "std_vs_512rows": {
            name: _std_agreement(policies[name], before, X[n_train : n_train + 200])
            for name in ("with_std", "with_std_float32")
        },
        "commands_and_fallbacks_identical": {
            name: same_commands(policies[name]) for name in ("with_std", "with_std_float32")
        },
        "quiet": {
            **{f"tick_{k}_ms": v for k, v in _ticks(policies, tick, reps).items()},
            "baseline_sklearn_pipeline_predict_ms": _percentiles(_time(lambda: pipe.predict(x1), reps)),
            "baseline_sklearn_predict_return_std_ms": _percentiles(
                _time(lambda: pipe.named_steps["model"].predict(pipe[:-1].transform(x1), return_std=True), reps)
            ),
        },
    }
    if args.stress:
        with _busy(2):
            results["stressed"] = {f"tick_{k}_ms": v for k, v in _ticks(policies, tick, reps).items()}
        results["stressed"]["busy_processes"] = 2
        results["ratio_stressed_vs_quiet"] = {
            k: {q: v[q] / results["quiet"][k][q] for q in ("p50", "p99")}
            for k, v in results["stressed"].items()
            if isinstance(v, dict)
        }
        stressed = results["stressed"]
        results["ratio_stressed_pinned_vs_blas_per_core"] = {
            q: stressed["tick_with_std_ms"][q] / stressed["tick_with_std_blas_per_core_ms"][q] for q in ("p50", "p99")
        }
    if args.artifact is not None:
        results["test_course_std_vs_512rows"] = _test_course(args.artifact, args.dataset)
    quiet = results["quiet"]
    def ratio(a: str, b: str) -> dict[str, float]:
        return {q: quiet[f"{a}_ms"][q] / quiet[f"{b}_ms"][q] for q in ("p50", "p99")}

    results["ratio_quiet"] = {
        "with_std_vs_512rows": ratio("tick_with_std", "tick_with_std_512rows"),
        "with_std_vs_blas_per_core": ratio("tick_with_std", "tick_with_std_blas_per_core"),
        "float32_vs_512rows": ratio("tick_with_std_float32", "tick_with_std_512rows"),
        "with_std_vs_sklearn_return_std": ratio("tick_with_std", "baseline_sklearn_predict_return_std"),
        "mean_only_vs_sklearn_predict": ratio("tick_mean_only", "baseline_sklearn_pipeline_predict"),
    }
    targets: dict[str, Any] = {
        "tick_p99_ms_max_quiet": 2.0,
        "tick_p99_ms_max_stressed": 10.0,
        "load_verify_s_max": 1.0,
        "quiet_ok": quiet["tick_with_std_ms"]["p99"] <= 2.0,
        "load_verify_ok": results["load_verify_ms"]["max"] <= 1000.0,
    }
    if args.stress:
        targets["stressed_ok"] = results["stressed"]["tick_with_std_ms"]["p99"] <= 10.0
    results["targets"] = targets
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
