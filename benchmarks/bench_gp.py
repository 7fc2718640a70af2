"""GP engine against scikit-learn's GaussianProcessRegressor on the same synthetic data.

    .venv/bin/python benchmarks/bench_gp.py [--quick] [--n 3000] [--d 19] [--sk-n-ard 1000] [--wide-d 363]
                                            [--max-evals-full B] [--wide-budget SECONDS]

Data: X uniform in [-1, 1]^d, y = sin(2 x0) + cos(3 x1) / 2 + x2 x3 / 2 + 0.3 x4^2 + N(0, 0.1^2) (five relevant
features, the rest irrelevant); test RMSE is against the noise-free function on 1,000 fresh points.

Each fit runs in its own subprocess (clean peak RSS, no shared caches), after a warm-up (imports, one tiny fit), with
the same BLAS thread count for both engines (``--threads``, default 1: the sweep runs one thread per cell).
Both engines start from the same hyper-parameters (signal variance 1, lengthscale sqrt(2 * total variance), noise
0.1 of the normalised target variance); scikit-learn runs its default single L-BFGS-B, ours its default
restarts. The log marginal likelihood of BOTH fitted hyper-parameter sets is evaluated by the same formula
(``ladpipe.learn.gp.log_marginal_likelihood`` on the normalised training targets, no jitter).

Cases: RBF and Matern 3/2 isotropic at --n; Matern 3/2 ARD with scikit-learn at --sk-n-ard (at 3,000 it takes
about 11 minutes) and ours at both --sk-n-ard and --n, scikit-learn's time extrapolated to --n by (n / n_sk)^3 at
the same evaluation count (stated as extrapolated); ARD on --wide-d features, ours only, for time and memory.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

REPO = Path(__file__).resolve().parents[1]
FloatArray = npt.NDArray[np.float64]


def make_data(n: int, d: int, seed: int = 0) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Training (X, y) with noise and a noise-free test set (Xt, ft)."""
    rng = np.random.default_rng(seed)

    def f(X: FloatArray) -> FloatArray:
        return np.asarray(np.sin(2 * X[:, 0]) + 0.5 * np.cos(3 * X[:, 1]) + 0.5 * X[:, 2] * X[:, 3]
                          + 0.3 * X[:, 4] ** 2)

    X = rng.uniform(-1, 1, size=(n, d))
    y = f(X) + 0.1 * rng.standard_normal(n)
    Xt = rng.uniform(-1, 1, size=(1000, d))
    return X, y, Xt, f(Xt)


def _rss_kib() -> int:
    with Path("/proc/self/statm").open() as fh:
        return int(fh.read().split()[1]) * resource.getpagesize() // 1024


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    """Fit one engine on one case; returns times, evaluations, hyper-parameters, LML, RMSE and memory."""
    from threadpoolctl import threadpool_limits

    from ladpipe.learn.gp import GaussianProcess, log_marginal_likelihood

    n, d, kernel, ard, threads = spec["n"], spec["d"], spec["kernel"], spec["ard"], spec["threads"]
    X, y, Xt, ft = make_data(n, d)
    l0 = math.sqrt(2.0 * float(X.var(0).sum()))
    evals = [0]
    if spec["engine"] == "ours":
        import torch

        torch.set_num_threads(threads)
        GaussianProcess(n_restarts=0).fit(X[:50, :3], y[:50])  # warm-up: torch import, first calls
        extra = {} if spec.get("max_evals_full") is None else {"max_evals_full": spec["max_evals_full"]}
        model: Any = GaussianProcess(kernel=kernel, ard=ard, n_threads=threads,
                                     time_budget_s=spec.get("budget") or None, **extra)
    else:
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

        class Counting(GaussianProcessRegressor):  # type: ignore[misc]
            def log_marginal_likelihood(self, *args: Any, **kwargs: Any) -> Any:
                evals[0] += 1
                return super().log_marginal_likelihood(*args, **kwargs)

        ls: Any = np.full(d, l0) if ard else l0
        base = RBF(ls, (1e-5, 1e5)) if kernel == "rbf" else Matern(ls, (1e-5, 1e5), nu=1.5)
        k = ConstantKernel(1.0, (1e-5, 1e5)) * base + WhiteKernel(0.1, (1e-8, 1e3))
        Counting(k, normalize_y=True, alpha=1e-10).fit(X[:50], y[:50])  # warm-up
        model = Counting(k, normalize_y=True, alpha=1e-10)
        evals[0] = 0
    rss0 = _rss_kib()
    with threadpool_limits(threads):
        t0, c0 = time.perf_counter(), time.process_time()
        model.fit(X, y)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if spec["engine"] == "ours":
        s2, lengthscale, noise = model.signal_var_, model.lengthscale_, model.noise_var_
        evals[0] = sum(r["evals"] for r in model.fit_report_ if r["n"] == n)
        stages = [(r["n"], r["evals"]) for r in model.fit_report_]
        cost = sum(r["cost"] for r in model.fit_report_)
    else:
        kern = model.kernel_
        s2, noise = kern.k1.k1.constant_value, kern.k2.noise_level
        lengthscale = np.broadcast_to(np.asarray(kern.k1.k2.length_scale, dtype=float), (d,))
        stages = [(n, evals[0])]
        cost = float(evals[0])
    ys = (y - y.mean()) / y.std()
    with threadpool_limits(threads):
        lml = log_marginal_likelihood(X, ys, lengthscale, s2, noise, kernel=kernel)
    rmse = float(np.sqrt(np.mean((model.predict(Xt) - ft) ** 2)))
    ls_arr = np.asarray(lengthscale)
    return {**spec, "wall_s": wall, "cpu_s": cpu, "evals_full": evals[0], "stages": stages, "lml": lml,
            "cost_full_evals": cost,
            "rmse": rmse, "peak_rss_mib": peak / 1024, "fit_rss_mib": (peak - rss0) / 1024,
            "signal_var": float(s2), "noise_var": float(noise),
            "lengthscale_min_med": [float(ls_arr.min()), float(np.median(ls_arr))]}


def run(spec: dict[str, Any]) -> dict[str, Any]:
    """One fit in a fresh subprocess."""
    out = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)], capture_output=True,
                         text=True, check=False, cwd=REPO)
    if out.returncode != 0:
        raise SystemExit(f"worker failed for {spec}:\n{out.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    print(f"  {result['engine']:7s} {result['kernel']:8s} ard={result['ard']!s:5s} n={result['n']:5d} "
          f"d={result['d']:3d}  wall {result['wall_s']:7.1f} s  cpu {result['cpu_s']:7.1f} s  "
          f"full-size evals {result['evals_full']:3d} (work {result['cost_full_evals']:5.1f})  "
          f"LML {result['lml']:10.3f}  RMSE {result['rmse']:.4f}  "
          f"fit RSS +{result['fit_rss_mib']:.0f} MiB", flush=True)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--d", type=int, default=19)
    ap.add_argument("--sk-n-ard", type=int, default=1000, help="scikit-learn's n for the ARD case")
    ap.add_argument("--wide-d", type=int, default=363)
    ap.add_argument("--wide-budget", type=float, default=0.0,
                    help="wall-time budget (s) for the wide ARD fit (0: none; max_evals_full bounds it)")
    ap.add_argument("--max-evals-full", type=float, default=None,
                    help="our max_evals_full for every fit (default: the estimator's default)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="n=800, ARD at 400, wide ARD at 800 (a few minutes)")
    ap.add_argument("--out", type=Path, help="write all results as JSON here")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return
    n, n_ard = (800, 400) if args.quick else (args.n, args.sk_n_ard)
    n_wide = 800 if args.quick else args.n
    common = {"d": args.d, "threads": args.threads, "max_evals_full": args.max_evals_full}
    results: list[dict[str, Any]] = []
    rows: list[str] = []
    print(f"bench_gp: threads={args.threads} (same for both engines); each fit in its own process; "
          f"ours max_evals_full={args.max_evals_full or 'default'}")
    for kernel in ("rbf", "matern32"):
        ours = run({"engine": "ours", "kernel": kernel, "ard": False, "n": n, **common})
        sk = run({"engine": "sklearn", "kernel": kernel, "ard": False, "n": n, **common})
        results += [ours, sk]
        rows.append(_row(f"{kernel} iso, n={n}, d={args.d}", ours, sk, measured=True))
    ours_small = run({"engine": "ours", "kernel": "matern32", "ard": True, "n": n_ard, **common})
    sk_small = run({"engine": "sklearn", "kernel": "matern32", "ard": True, "n": n_ard, **common})
    results += [ours_small, sk_small]
    rows.append(_row(f"matern32 ARD, n={n_ard}, d={args.d}", ours_small, sk_small, measured=True))
    if n != n_ard:
        ours_big = run({"engine": "ours", "kernel": "matern32", "ard": True, "n": n, **common})
        results.append(ours_big)
        scale = (n / n_ard) ** 3
        sk_extra = {**sk_small, "wall_s": sk_small["wall_s"] * scale, "cpu_s": sk_small["cpu_s"] * scale}
        rows.append(_row(f"matern32 ARD, n={n}, d={args.d} (sklearn EXTRAPOLATED x{scale:.0f} from n={n_ard})",
                         ours_big, sk_extra, measured=False))
    wide = run({"engine": "ours", "kernel": "matern32", "ard": True, "n": n_wide, "d": args.wide_d,
                "threads": args.threads, "budget": args.wide_budget, "max_evals_full": args.max_evals_full})
    results.append(wide)
    print("\nspeed-up = scikit-learn time / ours (CPU seconds; wall in brackets); dLML = ours - sklearn (nats)")
    for row in rows:
        print(row)
    print(f"matern32 ARD, n={n_wide}, d={args.wide_d}, ours only (time budget {args.wide_budget:.0f} s, "
          f"work {wide['cost_full_evals']:.1f} full-size evaluations): "
          f"wall {wide['wall_s']:.1f} s, cpu {wide['cpu_s']:.1f} s, LML {wide['lml']:.2f}, RMSE {wide['rmse']:.4f}, "
          f"peak RSS {wide['peak_rss_mib']:.0f} MiB (fit +{wide['fit_rss_mib']:.0f} MiB), stages {wide['stages']}")
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))


def _row(name: str, ours: dict[str, Any], sk: dict[str, Any], *, measured: bool) -> str:
    cpu, wall = sk["cpu_s"] / ours["cpu_s"], sk["wall_s"] / ours["wall_s"]
    lml = f"dLML {ours['lml'] - sk['lml']:+.3f}" if measured else "dLML n/a (different n)"
    return (f"{name}: speed-up {cpu:5.1f}x ({wall:5.1f}x)  cpu {sk['cpu_s']:.1f} s vs {ours['cpu_s']:.1f} s  {lml}  "
            f"RMSE ours {ours['rmse']:.4f} "
            f"sklearn {sk['rmse']:.4f}  fit RSS ours +{ours['fit_rss_mib']:.0f} MiB, "
            f"sklearn +{sk['fit_rss_mib']:.0f} MiB")


if __name__ == "__main__":
    main()
