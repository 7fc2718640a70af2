"""Runtime latency: one tick of Autoenc16 + GP Matern 3/2 (about 3,000 training samples) on one core.

Measures, in one run: load + verify of the artifact; per-tick latency of ``AssistPolicy.predict`` from raw
observations (scan merge + inversion + features + model, with and without the GP's standard deviation); and
the
baseline, the in-memory scikit-learn pipeline's ``predict`` on one feature row. Targets: p99 <= 2 ms per tick,
load + verify < 1 s.

    .venv/bin/python benchmarks/bench_runtime.py [--quick] [--json OUT]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, as on the chair; must precede the numpy import

import argparse  # noqa: E402  after the thread settings
import json  # noqa: E402  after the thread settings
import tempfile  # noqa: E402  after the thread settings
import time  # noqa: E402  after the thread settings
from pathlib import Path  # noqa: E402  after the thread settings
from typing import Any  # noqa: E402  after the thread settings

import numpy as np  # noqa: E402  after the thread settings


def _percentiles(ns: list[int]) -> dict[str, float]:
    ms = np.asarray(ns, dtype=np.float64) / 1e6
    return {
        "p50": float(np.percentile(ms, 50)),
        "p90": float(np.percentile(ms, 90)),
        "p99": float(np.percentile(ms, 99)),
        "max": float(ms.max()),
    }


def _time(fn: Any, reps: int) -> list[int]:
    for _ in range(min(20, reps)):
        fn()
    out = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        fn()
        out.append(time.perf_counter_ns() - t0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1,000 samples and fewer ticks (a smoke run)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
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
        mean_only = AssistPolicy.load(out, allow_unsigned=True, with_std=False)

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

    def tick(p: AssistPolicy) -> Any:
        return lambda: p.predict(obs[next(it) % len(obs)])

    x1 = X[n_train : n_train + 1]
    results: dict[str, Any] = {
        "n_train": n_train,
        "fit_s": fit_s,
        "artifact_mb": size / 2**20,
        "load_verify_ms": _percentiles(load_ns),
        "tick_with_std_ms": _percentiles(_time(tick(policy), reps)),
        "tick_mean_only_ms": _percentiles(_time(tick(mean_only), reps)),
        "model_only_with_std_ms": _percentiles(_time(lambda: policy.predict_features(x1), reps)),
        "baseline_sklearn_pipeline_predict_ms": _percentiles(_time(lambda: pipe.predict(x1), reps)),
        "baseline_sklearn_predict_return_std_ms": _percentiles(
            _time(lambda: pipe.named_steps["model"].predict(pipe[:-1].transform(x1), return_std=True), reps)
        ),
    }
    base = results["baseline_sklearn_pipeline_predict_ms"]["p50"]
    results["ratio_tick_with_std_p50_vs_baseline"] = results["tick_with_std_ms"]["p50"] / base
    results["ratio_tick_mean_only_p50_vs_baseline"] = results["tick_mean_only_ms"]["p50"] / base
    results["targets"] = {
        "tick_p99_ms_max": 2.0,
        "load_verify_s_max": 1.0,
        "tick_p99_ok_with_std": results["tick_with_std_ms"]["p99"] <= 2.0,
        "tick_p99_ok_mean_only": results["tick_mean_only_ms"]["p99"] <= 2.0,
        "load_verify_ok": results["load_verify_ms"]["max"] <= 1000.0,
    }
    text = json.dumps(results, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")


if __name__ == "__main__":
    main()
