"""Runtime latency: one tick of Autoenc16 + GP Matern 3/2 (about 3,000 training samples), quiet and under load.

Measures, in one run: load + verify of the artifact; per-tick latency of ``AssistPolicy.predict`` from raw
observations (scan merge + inversion + features + model) with the uncertainty fallback on (``max_std_share``
0.5) and the GP's std as the runtime computes it for that decision (bounded from the top eigenvectors of
``A = K + noise``, exact from ``L^-1`` only where the bounds cannot decide: ``ladpipe.runtime.ops.GaussianProcess``);
against the same tick with the exact std (float64 ``L^-1`` in the artifact's 512-row blocks: the baseline of
the bounded std), the exact std in 128-row blocks (a rejected trick: finer blocks read fewer zeros), ``L^-1`` in
float32 (halves the exact std's memory traffic; measured to show why it is not used), BLAS at a thread per core
(the baseline of the one-thread pin) and without the std (no uncertainty fallback); and the in-memory
scikit-learn pipeline's ``predict`` (with and without ``return_std``) on one feature row. On every probe tick
each variant's command and fallback must equal the exact std's, and the share of ticks that needed the exact
path is counted.

``--stress`` measures the ticks again while two busy processes (pure-Python loops, as ROS drivers and a
planner keep a chair's cores busy) compete for the cores, and reports quiet and stressed p50/p99 and their
ratios. ``--artifact DIR --dataset DIR`` also runs a trained artifact over the dataset's test rows (the test
course): every row's fallback decision with the bounded std against the exact std (the differences counted
and listed: there must be none), the bounded std's overstatement of the exact one (median/max), the share of
rows on the exact path, how often the artifact's limit (and other candidate limits) would fire, and the
model's tick (features to output) bounded against exact. Targets: tick p99 <= 2 ms with the fallback on a quiet
core, <= 10 ms stressed; load + verify < 1 s.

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


def _ratio(table: dict[str, Any], a: str, b: str) -> dict[str, float]:
    """p50 and p99 of ``table[a + "_ms"]`` over those of ``table[b + "_ms"]`` (a same-run ratio)."""
    return {q: table[f"{a}_ms"][q] / table[f"{b}_ms"][q] for q in ("p50", "p99")}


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


def _std_variant(policy: Any, dtype: type[np.floating[Any]] = np.float64, rows: int | None = None) -> Any:
    """A copy of ``policy`` whose GP heads use the exact std (their eigenvectors dropped) from ``L^-1`` in
    ``dtype`` and ``rows``-row blocks (``None``: the artifact's own blocks), read again from the artifact's
    files."""
    variant = copy.copy(policy)
    heads = []
    for spec, head in zip(policy.manifest["pipeline"]["heads"], policy.program.heads, strict=True):
        if not (isinstance(head, ops.GaussianProcess) and head.has_std):
            heads.append(head)
            continue
        arrays = load_arrays((policy.path / spec["file"]).read_bytes(), policy.path / spec["file"])
        stored = [arrays[f"linv_{i:03d}"] for i in range(int(spec["std_blocks"]))]
        gp = copy.copy(head)
        gp.blocks = ops.std_blocks(stored, head.X_train.shape[0], dtype, rows)
        gp.eig_vectors = None
        heads.append(gp)
    variant.program = ops.Program(policy.program.steps, tuple(heads), policy.program.n_in, policy.program.n_out)
    return variant


def _rows_std(policy: Any, X: np.ndarray) -> np.ndarray:
    """The std ``predict`` decides with, one tick (one feature row) at a time."""
    return np.vstack([policy.predict_features(x[None, :])[1] for x in X])


def _overstatement(bounded: Any, exact: Any, X: np.ndarray) -> dict[str, Any]:
    """The bounded std against the exact std on feature rows ``X``: relative overstatement (never negative
    beyond rounding) and the rows whose fallback decision differs (there must be none)."""
    got, ref = _rows_std(bounded, X), _rows_std(exact, X)
    rel = got / ref - 1.0
    differ = [
        {"row": i, "bounded": a, "exact": b}
        for i in range(len(X))
        if ((a := bounded.uncertain(got[i])) is None) != ((b := exact.uncertain(ref[i])) is None)
    ]
    return {
        "rows": len(X),
        "std_share_of_prior": _quantiles((ref / exact.program.prior_std()).ravel()),
        "overstatement_rel": {"median": float(np.median(rel)), "max": float(rel.max()), "min": float(rel.min())},
        "fallback_decision_differences": len(differ),
        "differences": differ,
    }


def _quantiles(a: np.ndarray) -> dict[str, float]:
    return {f"p{q:g}": float(np.percentile(a, q)) for q in (0, 50, 90, 99, 100)}


def _eigen_use(policy: Any, X: np.ndarray) -> dict[str, Any]:
    """How many eigenvectors each tick's decision used (``-1``: the exact path), one feature row at a time."""
    used: list[int] = []
    for x in X:
        Z = x[None, :]
        for step in policy.program.steps:
            Z = step(Z)
        for head in policy.program.heads:
            if isinstance(head, ops.GaussianProcess) and head.eig_vectors is not None and policy.max_std_share:
                limit = policy.max_std_share**2 * head.prior_var
                used.append(int(head.bounded_var(head.cross_kernel(Z), limit)[1][0]))
    counts = {str(k): int(v) for k, v in zip(*np.unique(used, return_counts=True), strict=True)}
    return {
        "ticks": len(used),
        "exact_path_share": float(np.mean(np.asarray(used) < 0)) if used else None,
        "eigenvectors_used": counts,
        "eigenvectors_stored": [
            int(h.eig_vectors.shape[0]) for h in policy.program.heads if getattr(h, "eig_vectors", None) is not None
        ],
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


def _test_course(artifact: Path, dataset: Path, reps: int) -> dict[str, Any]:
    """A trained artifact on the dataset's test rows: the fallback decisions with the bounded std against the
    exact std, the overstatement, the exact path's share, how often candidate limits fire, and the model's tick."""
    import polars as pl

    from ladpipe.runtime import AssistPolicy
    from ladpipe.runtime.features import feature_matrix

    policy = AssistPolicy.load(artifact, allow_unsigned=True)
    info = json.loads((dataset / "info.json").read_text())
    test = pl.read_parquet(dataset / info["data_file"]).filter(pl.col("split") == "test")
    scan = np.stack(test["scan"].to_numpy()) if policy.spec.scan else None
    X = feature_matrix(scan, {n: test[n].to_numpy() for n in policy.spec.scalars}, policy.spec)
    exact = _std_variant(policy)
    out = {"artifact": str(artifact), "max_std_share": policy.max_std_share, **_overstatement(policy, exact, X)}
    share = (_rows_std(exact, X) / exact.program.prior_std()).max(1)
    out["fires_share_of_rows"] = {f"{c:g}": float(np.mean(share > c)) for c in (0.1, 0.2, 0.3, 0.5)}
    out["eigen_use"] = _eigen_use(policy, X)
    out["model_tick"] = _model_ticks(policy, exact, X, reps)
    return out


def _model_ticks(bounded: Any, exact: Any, X: np.ndarray, reps: int) -> dict[str, Any]:
    """The model's tick (feature row to outputs and std), bounded against exact, cycling through ``X``."""
    it = iter(range(10**9))

    def tick(p: Any) -> Callable[[], Any]:
        return lambda: p.predict_features(X[next(it) % len(X)][None, :])

    ms = {name: _percentiles(_time(tick(p), reps)) for name, p in (("bounded", bounded), ("exact", exact))}
    return {**ms, "ratio_bounded_vs_exact": {q: ms["bounded"][q] / ms["exact"][q] for q in ("p50", "p99")}}


def _ticks(policies: dict[str, Any], tick: Callable[[Any], Callable[[], Any]], reps: int) -> dict[str, Any]:
    """Each policy's tick percentiles, then the runtime's tick with BLAS at a thread per core (the default
    before the runtime pinned it: the baseline of the pin)."""
    from threadpoolctl import threadpool_limits

    out = {name: _percentiles(_time(tick(p), reps)) for name, p in policies.items()}
    with threadpool_limits(limits=os.cpu_count() or 1, user_api="blas"):
        out["bounded_std_blas_per_core"] = _percentiles(_time(tick(policies["bounded_std"]), reps))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1,000 samples and fewer ticks (a smoke run)")
    parser.add_argument("--stress", action="store_true", help="also measure with two competing busy processes")
    parser.add_argument("--artifact", type=Path, help="a trained artifact to run over --dataset's test rows")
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
        t0 = time.perf_counter()
        out = export_policy(
            pipe,
            Path(tmp) / "assist-policy",
            meta=example_meta("Autoenc16", "GP-Matern32", n_train, max_std_share=0.5),
            probe=X[n_train : n_train + 32],
        )
        export_s = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in out.iterdir())
        load_ns = _time(lambda: AssistPolicy.load(out, allow_unsigned=True), 5 if args.quick else 10)
        policy = AssistPolicy.load(out, allow_unsigned=True)
        policies = {
            "bounded_std": policy,
            "exact_std": _std_variant(policy),
            "exact_std_128rows": _std_variant(policy, rows=128),
            "exact_std_float32": _std_variant(policy, np.float32),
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

    exact = [policies["exact_std"].predict(o) for o in obs]

    def same_commands(p: Any) -> bool:
        return all(
            (a.linear, a.angular, a.fallback) == (b.linear, b.angular, b.fallback)
            for a, b in zip((p.predict(o) for o in obs), exact, strict=True)
        )

    x1 = X[n_train : n_train + 1]
    probe = X[n_train : n_train + 200]
    graded = probe.copy()
    graded[:, -1] += np.linspace(0.0, 20.0, len(graded))
    f32, f64 = _rows_std(policies["exact_std_float32"], probe), _rows_std(policies["exact_std"], probe)
    results: dict[str, Any] = {
        "n_train": n_train,
        "fit_s": fit_s,
        "export_s": export_s,
        "artifact_mb": size / 2**20,
        "blas_threads": _blas_threads(),
        "load_verify_ms": _percentiles(load_ns),
        "probe_ticks_falling_back": sum(p.fallback is not None for p in exact),
        "bounded_vs_exact_std": _overstatement(policy, policies["exact_std"], probe),
        "eigen_use": _eigen_use(policy, probe),
        # the probe rows with the driver's turn rate moved 0 to 20 rad/s out: from assisting to extrapolating
        "graded": {
            **_overstatement(policy, policies["exact_std"], graded),
            "fires_share_of_rows": float(np.mean([policy.uncertain(s) is not None for s in _rows_std(policy, graded)])),
            "eigen_use": _eigen_use(policy, graded),
            "model_tick": _model_ticks(policy, policies["exact_std"], graded, reps),
        },
        "commands_and_fallbacks_identical_to_exact_std": {
            name: same_commands(policies[name]) for name in ("bounded_std", "exact_std_128rows", "exact_std_float32")
        },
        "float32_std_rel_diff_max": float(np.max(np.abs(f32 / f64 - 1))),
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
        results["ratio_stressed"] = {
            "bounded_vs_exact_std": _ratio(stressed, "tick_bounded_std", "tick_exact_std"),
            "bounded_vs_mean_only": _ratio(stressed, "tick_bounded_std", "tick_mean_only"),
            "pinned_vs_blas_per_core": _ratio(stressed, "tick_bounded_std", "tick_bounded_std_blas_per_core"),
        }
    if args.artifact is not None:
        results["test_course"] = _test_course(args.artifact, args.dataset, reps)
    quiet = results["quiet"]

    def ratio(a: str, b: str) -> dict[str, float]:
        return _ratio(quiet, a, b)

    results["ratio_quiet"] = {
        "bounded_vs_exact_std": ratio("tick_bounded_std", "tick_exact_std"),
        "bounded_vs_mean_only": ratio("tick_bounded_std", "tick_mean_only"),
        "exact_std_vs_128rows": ratio("tick_exact_std", "tick_exact_std_128rows"),
        "exact_float32_vs_float64": ratio("tick_exact_std_float32", "tick_exact_std"),
        "pinned_vs_blas_per_core": ratio("tick_bounded_std", "tick_bounded_std_blas_per_core"),
        "bounded_vs_sklearn_return_std": ratio("tick_bounded_std", "baseline_sklearn_predict_return_std"),
        "mean_only_vs_sklearn_predict": ratio("tick_mean_only", "baseline_sklearn_pipeline_predict"),
    }
    targets: dict[str, Any] = {
        "tick_p99_ms_max_quiet": 2.0,
        "tick_p99_ms_max_stressed": 10.0,
        "load_verify_s_max": 1.0,
        "quiet_ok": quiet["tick_bounded_std_ms"]["p99"] <= 2.0,
        "load_verify_ok": results["load_verify_ms"]["max"] <= 1000.0,
    }
    if args.stress:
        targets["stressed_ok"] = results["stressed"]["tick_bounded_std_ms"]["p99"] <= 10.0
    targets["decisions_identical"] = results["bounded_vs_exact_std"]["fallback_decision_differences"] == 0 and (
        "test_course" not in results or results["test_course"]["fallback_decision_differences"] == 0
    )
    results["targets"] = targets
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
