"""The policy's computation as a few numpy operations, rebuilt from the manifest's ``pipeline`` and its
arrays.

Transform steps map features ``(n, d)`` to ``(n, d')``: ``take`` (keep columns: FullScan, SubSamp, NoScan),
``scan_encoder`` (PCA and autoencoders over the leading scan columns, the scalars passed through) and
``standardize``. Heads map features to outputs ``(n, k)``: ``linear``, ``kernel`` (SVR), ``gp`` (mean and,
where exported, the latent standard deviation: exact, or bounded for the uncertainty fallback's decision) and
``trees`` (random forests and gradient boosting as flat node arrays). Each op checks its arrays' shapes when it
is built, so a bad artifact fails at load, not mid-drive.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import F64
from ladpipe.errors import VerificationError

__all__ = [
    "DECISION_MARGIN",
    "EIG_CHUNK",
    "STD_DTYPE",
    "STD_MIN_VECTORS",
    "Head",
    "Program",
    "Step",
    "build_program",
    "sigmoid",
    "std_blocks",
]

Arrays = Mapping[str, npt.NDArray[Any]]


def sigmoid(z: F64) -> F64:
    """The logistic function, written as the learner's encoder writes it (bit-identical results)."""
    out: F64 = 0.5 * (1.0 + np.tanh(0.5 * z))
    return out


_ACTIVATIONS: dict[str, Callable[[F64], F64]] = {
    "identity": lambda z: z,
    "sigmoid": sigmoid,
    "tanh": np.tanh,
    "relu": lambda z: np.maximum(z, 0.0),
}


class Step:
    """A transform ``(n, d_in) -> (n, d_out)``."""

    n_in: int
    n_out: int

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        raise NotImplementedError

    def __call__(self, X: F64) -> F64:
        raise NotImplementedError


class Head:
    """A model ``(n, d) -> (n, k)`` mean and optional ``(n, k)`` standard deviation."""

    n_in: int
    n_out: int
    has_std: bool = False

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        raise NotImplementedError

    def __call__(self, X: F64, with_std: bool, max_std_share: float | None = None) -> tuple[F64, F64 | None]:
        """Mean and, with ``with_std`` where the head has one, std. ``max_std_share`` is the fallback's limit
        (std over the prior std): a head whose std is bounded rather than exact reports one that decides
        ``std > max_std_share * prior_std`` exactly as the exact std does."""
        raise NotImplementedError

    def prior_std(self) -> F64:
        """Per output, the std before any data (the scale ``max_std_share`` is a share of); NaN without std."""
        return np.full(self.n_out, np.nan)


def _bad(what: str) -> VerificationError:
    return VerificationError(what, fix="re-export the artifact with `ladpipe train`")


def _get(arrays: Arrays, key: str, ndim: int, dtype: str = "f") -> npt.NDArray[Any]:
    if key not in arrays:
        raise _bad(f"array {key!r} missing")
    a = arrays[key]
    if a.ndim != ndim or a.dtype.kind not in dtype:
        raise _bad(f"array {key!r} has shape {a.shape} dtype {a.dtype}, expected {ndim}-d of kind {dtype!r}")
    return a


class Take(Step):
    """Keep the listed columns."""

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        self.columns = _get(arrays, "columns", 1, "iu").astype(np.intp)
        self.n_in = int(spec["n_in"])
        self.n_out = int(self.columns.shape[0])
        if self.columns.size and (self.columns.min() < 0 or self.columns.max() >= self.n_in):
            raise _bad("take: column index out of range")

    def __call__(self, X: F64) -> F64:
        return X[:, self.columns]


class ScanEncoder(Step):
    """``h = act((scan - shift) / divide @ W + b)`` layer by layer over the first ``n_scan`` columns."""

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        self.n_in = int(spec["n_in"])
        self.n_scan = int(spec["n_scan"])
        self.shift: F64 | None = _get(arrays, "shift", 1)
        self.divide: float | None = float(_get(arrays, "divide", 0))
        if not (math.isfinite(self.divide) and self.divide != 0.0):
            raise _bad(f"scan_encoder: divide is {self.divide}")
        acts = list(spec["activations"])
        self.layers: list[tuple[F64, F64 | None, Callable[[F64], F64]]] = []
        width = self.n_scan
        for i, name in enumerate(acts):
            if name not in _ACTIVATIONS:
                raise _bad(f"scan_encoder: unknown activation {name!r}")
            W = _get(arrays, f"W{i}", 2)
            b: F64 | None = _get(arrays, f"b{i}", 1)
            if W.shape[0] != width or (b is not None and b.shape != (W.shape[1],)):
                raise _bad(f"scan_encoder: layer {i} has shape {W.shape}, expected ({width}, ...)")
            self.layers.append((W, b, _ACTIVATIONS[name]))
            width = W.shape[1]
        if self.shift is not None and self.shift.shape != (self.n_scan,):
            raise _bad("scan_encoder: shift does not match n_scan")
        self.n_out = width + self.n_in - self.n_scan

    def __call__(self, X: F64) -> F64:
        h = X[:, : self.n_scan]
        if self.shift is not None:
            h = h - self.shift
        if self.divide is not None:
            h = h / self.divide
        for W, b, act in self.layers:
            z = h @ W
            h = act(z if b is None else z + b)
        return np.hstack([h, X[:, self.n_scan :]])


class Standardize(Step):
    """``(X - mean) / scale``."""

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        self.mean: F64 | None = _get(arrays, "mean", 1)
        self.scale: F64 | None = _get(arrays, "scale", 1)
        self.n_in = self.n_out = int(spec["n_in"])
        for a in (self.mean, self.scale):
            if a is not None and a.shape != (self.n_in,):
                raise _bad("standardize: mean/scale do not match the feature count")
        if self.scale is not None and not bool(np.all(np.isfinite(self.scale) & (self.scale != 0))):
            raise _bad("standardize: scale holds a zero or a value that is not finite")

    def __call__(self, X: F64) -> F64:
        if self.mean is not None:
            X = X - self.mean
        if self.scale is not None:
            X = X / self.scale
        return X


class Linear(Head):
    """``X @ coef.T + intercept``."""

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        self.coef = _get(arrays, "coef", 2)
        self.intercept = _get(arrays, "intercept", 1)
        self.n_out, self.n_in = self.coef.shape
        if self.intercept.shape != (self.n_out,):
            raise _bad("linear: intercept does not match coef")

    def __call__(self, X: F64, with_std: bool, max_std_share: float | None = None) -> tuple[F64, F64 | None]:
        return X @ self.coef.T + self.intercept, None


def _kernel_fn(name: str, gamma: float, coef0: float, degree: float) -> Callable[[F64, F64], F64]:
    if name == "linear":
        return lambda X, S: X @ S.T
    if name == "rbf":

        def rbf(X: F64, S: F64) -> F64:
            d2 = (X**2).sum(1)[:, None] - 2.0 * (X @ S.T) + (S**2).sum(1)[None, :]
            out: F64 = np.exp(-gamma * np.maximum(d2, 0.0))
            return out

        return rbf
    if name == "poly":
        return lambda X, S: (gamma * (X @ S.T) + coef0) ** degree
    if name == "sigmoid":
        return lambda X, S: np.tanh(gamma * (X @ S.T) + coef0)
    raise _bad(f"kernel: unknown kernel {name!r}")


class KernelExpansion(Head):
    """``sum_i dual_i K(x, support_i) + intercept`` (SVR)."""

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        self.support = _get(arrays, "support", 2)
        self.dual = _get(arrays, "dual", 2)
        self.intercept = _get(arrays, "intercept", 1)
        self.n_in = self.support.shape[1]
        self.n_out = self.dual.shape[1]
        if self.dual.shape[0] != self.support.shape[0] or self.intercept.shape != (self.n_out,):
            raise _bad("kernel: dual/intercept do not match the support vectors")
        self.k = _kernel_fn(
            str(spec["kernel"]),
            float(spec.get("gamma", 1.0)),
            float(spec.get("coef0", 0.0)),
            float(spec.get("degree", 3)),
        )

    def __call__(self, X: F64, with_std: bool, max_std_share: float | None = None) -> tuple[F64, F64 | None]:
        return self.k(X, self.support) @ self.dual + self.intercept, None


def _stationary(name: str) -> Callable[[F64], F64]:
    def matern12(d: F64) -> F64:
        return np.exp(-d)

    def matern32(d: F64) -> F64:
        s = d * np.sqrt(3.0)
        out: F64 = (1.0 + s) * np.exp(-s)
        return out

    def matern52(d: F64) -> F64:
        s = d * np.sqrt(5.0)
        out: F64 = (1.0 + s + s**2 / 3.0) * np.exp(-s)
        return out

    def rbf(d: F64) -> F64:
        return np.exp(-0.5 * d**2)

    table = {"matern12": matern12, "matern32": matern32, "matern52": matern52, "rbf": rbf}
    if name not in table:
        raise _bad(f"gp: unknown kernel {name!r} (known: {sorted(table)})")
    return table[name]


#: Precision of ``L^-1`` as the runtime holds it for the GP's std: float64, as stored. A tick's std streams
#: the whole lower triangle (n^2 / 2 entries), so float32 would halve its memory traffic, but ``prior - |v|^2``
#: cancels: with a small noise variance float32 loses every digit (``benchmarks/bench_runtime.py`` shows it).
STD_DTYPE = np.float64
def std_blocks(
    stored: list[npt.NDArray[Any]], n: int, dtype: type[np.floating[Any]], rows: int | None = None
) -> list[npt.NDArray[np.floating]]:
    """The artifact's row blocks of lower-triangular ``L^-1`` (block ``i``: its rows, columns up to its last
    row), optionally re-cut into blocks of ``rows`` rows each cut at its own last row (None: as stored; finer
    blocks read fewer zeros, but 128-row blocks gained under 5 % of the exact std's tick: bench_runtime's
    ``exact_std_vs_128rows``), in ``dtype``. Refuses a block that is not lower-triangular there (a nonzero entry
    above the diagonal would be dropped)."""
    out: list[npt.NDArray[np.floating]] = []
    start = 0
    for B in stored:
        end = start + B.shape[0]
        if B.shape[1] < end or B.shape[1] > n:
            raise _bad(f"gp: an L^-1 block of shape {B.shape} at row {start} is not a lower-triangular row block")
        step = rows or B.shape[0]
        for a in range(0, B.shape[0], step):
            b = min(a + step, B.shape[0])
            if np.any(B[a:b, start + b :]):
                raise _bad(f"gp: L^-1 has a nonzero entry above the diagonal in rows {start + a}-{start + b}")
            out.append(np.ascontiguousarray(B[a:b, : start + b], dtype=dtype))
        start = end
    return out


#: Eigenvectors of ``A`` added per refinement of the std's bounds (one gemv of this many rows of ``U^T``).
#: The bounded tick against the exact one: ``benchmarks/bench_runtime.py`` ``ratio_quiet.bounded_vs_exact_std``.
EIG_CHUNK = 64
#: Half-width, as a share of the prior variance, of the band around the fallback's limit in which a bound
#: does not decide: rounding in the bounds and in the exact std is many orders of magnitude smaller, so a
#: decision taken outside the band is the one the exact std takes; inside it the exact std is computed.
DECISION_MARGIN = 1e-6
#: Eigenvectors every bounded std uses at least, so that the std a tick reports (the upper bound) stays near
#: the exact one in the data (with none the bound is ``prior - |k|^2 / mu_1``, several times the exact std);
#: one chunk, a gemv of 64 rows of ``U^T`` per tick.
STD_MIN_VECTORS = EIG_CHUNK


class GaussianProcess(Head):
    """``signal_var * k(|x - x_i| / lengthscale) @ alpha`` rescaled; the latent std from ``A = K + noise``.

    The ``x_i`` are the training rows, or a GP's inducing points where it conditions on more rows through them
    (``ladpipe.learn._gp_sparse``: then ``A^-1 = Kzz^-1 - S^-1``; the head computes the same formulas).
    The exact variance is ``prior - |L^-1 k|^2`` from row blocks of ``L^-1`` (reading all of it, ``n^2 / 2``
    doubles a tick). Artifacts that store ``A``'s top eigenvectors ``U_r`` (rows of ``eig_vectors``), its top
    eigenvalues ``mu`` (descending, ``eig_values``) and ``eig_floor`` (a guaranteed lower bound on every
    eigenvalue: the smallest diagonal noise term, as ``K`` is positive semi-definite; for inducing points the
    inverse of ``A^-1``'s largest eigenvalue, with an allowance for rounding) also give, for the
    fallback's decision, bounds that need only a few rows of ``U^T``: with ``c = U_r^T k`` and
    ``res = |k|^2 - |c|^2 >= 0`` the part of ``k`` outside those vectors,
    ``q = k^T A^-1 k`` lies in ``[q_r + res / mu_{r+1}, q_r + res / eig_floor]`` where ``q_r = sum c_i^2 / mu_i``,
    so ``var = prior - q`` lies in ``[prior - q_r - res / eig_floor, prior - q_r - res / mu_{r+1}]``. ``r``
    grows by :data:`EIG_CHUNK` until the interval lies clear of the limit (by :data:`DECISION_MARGIN`);
    a row still undecided when the stored vectors run out gets the exact std. The std reported on that path
    is the interval's upper end, never below the exact std (the exact one where it was computed); without a
    limit, or without the eigen arrays, every std is exact.
    """

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        self.X_train = _get(arrays, "X_train", 2)
        self.alpha = _get(arrays, "alpha", 2)
        ls = _get(arrays, "lengthscale", 1)
        self.y_mean = _get(arrays, "y_mean", 1)
        self.y_scale = _get(arrays, "y_scale", 1)
        self.signal_var = float(spec["signal_var"])
        self.prior_var = self.signal_var + float(spec.get("std_noise_var", 0.0))
        self.kernel = _stationary(str(spec["kernel"]))
        self.kernel_name = str(spec["kernel"])
        n, self.n_in = self.X_train.shape
        self.n_out = self.alpha.shape[1]
        if self.alpha.shape[0] != n or ls.shape not in ((1,), (self.n_in,)):
            raise _bad("gp: alpha/lengthscale do not match X_train")
        if self.y_mean.shape != (self.n_out,) or self.y_scale.shape != (self.n_out,):
            raise _bad("gp: y_mean/y_scale do not match alpha")
        self.lengthscale = ls
        self.X_scaled = self.X_train / ls
        self.expanded = spec.get("distance", "direct") == "expanded"
        self.sq_norms = (self.X_scaled * self.X_scaled).sum(1)
        stored = [_get(arrays, f"linv_{i:03d}", 2) for i in range(int(spec.get("std_blocks", 0)))]
        if stored and sum(b.shape[0] for b in stored) != n:
            raise _bad("gp: the L^-1 blocks do not cover the training set")
        #: ``L^-1`` as held for the std: the artifact's lower-triangular row blocks in STD_DTYPE.
        self.blocks: list[npt.NDArray[np.floating]] = std_blocks(stored, n, STD_DTYPE)
        self.has_std = bool(self.blocks)
        #: ``U_r^T`` (r, n), ``mu`` (r or r + 1,) and the eigenvalue floor; ``None``: every std is exact.
        self.eig_vectors: F64 | None = None
        self.eig_values: F64 = np.zeros(0)
        self.eig_floor = 0.0
        if "eig_vectors" in arrays or "eig_values" in arrays or "eig_floor" in spec:
            self._load_eigen(spec, arrays, n)
        self.chunk = max(1, 2_000_000 // max(1, n * self.n_in))

    def _load_eigen(self, spec: Mapping[str, Any], arrays: Arrays, n: int) -> None:
        if not self.has_std:
            raise _bad("gp: eigen arrays without the L^-1 blocks of the exact std")
        U = _get(arrays, "eig_vectors", 2)
        mu = _get(arrays, "eig_values", 1)
        floor = float(spec.get("eig_floor", math.nan))
        r = U.shape[0]
        if U.shape[1] != n or not 1 <= r <= n or mu.shape != (min(r + 1, n),):
            raise _bad(f"gp: eig_vectors {U.shape} / eig_values {mu.shape} do not match {n} training rows")
        if not (np.all(np.isfinite(U)) and np.all(np.isfinite(mu)) and math.isfinite(floor) and floor > 0):
            raise _bad("gp: an eigen array or eig_floor is not finite and positive")
        if np.any(np.diff(mu) > 0) or floor > float(mu[-1]):
            raise _bad("gp: eig_values are not descending down to at least eig_floor")
        self.eig_vectors = np.ascontiguousarray(U, dtype=np.float64)
        self.eig_values = np.ascontiguousarray(mu, dtype=np.float64)
        self.eig_floor = floor

    def prior_std(self) -> F64:
        out: F64 = np.sqrt(self.prior_var) * self.y_scale if self.has_std else super().prior_std()
        return out

    def kernel_sq(self, d2: F64) -> F64:
        """``signal_var * k`` from squared scaled distances, in the learner's operation order."""
        if self.kernel_name == "rbf":
            return self.signal_var * np.exp(-0.5 * d2)
        if self.kernel_name == "matern32":
            r = np.sqrt(3.0 * d2)
            return self.signal_var * (1.0 + r) * np.exp(-r)
        return self.signal_var * self.kernel(np.sqrt(d2))

    def cross_kernel(self, X: F64) -> F64:
        """``k(X, X_train)`` (rows, n) as the learner computes it."""
        Xs = X / self.lengthscale
        if self.expanded:  # |a|^2 + |b|^2 - 2ab, as ladpipe.learn.gp.kernel_matrix computes it
            d2 = np.maximum(
                (Xs * Xs).sum(1)[:, None] + self.sq_norms[None, :] - 2.0 * (Xs @ self.X_scaled.T), 0.0
            )
        else:  # the direct difference, as scipy's cdist computes it
            d2 = ((Xs[:, None, :] - self.X_scaled[None, :, :]) ** 2).sum(-1)
        return self.kernel_sq(d2)

    def __call__(self, X: F64, with_std: bool, max_std_share: float | None = None) -> tuple[F64, F64 | None]:
        if X.shape[0] > self.chunk:  # bound the (rows, n_train, d) difference tensor
            parts = [self(X[i : i + self.chunk], with_std, max_std_share) for i in range(0, X.shape[0], self.chunk)]
            std = None if parts[0][1] is None else np.vstack([p[1] for p in parts if p[1] is not None])
            return np.vstack([p[0] for p in parts]), std
        K = self.cross_kernel(X)
        mean = (K @ self.alpha) * self.y_scale + self.y_mean
        if not (with_std and self.has_std):
            return mean, None
        if max_std_share is None or self.eig_vectors is None:
            var = self.exact_var(K)
        else:
            var, _ = self.bounded_var(K, max_std_share**2 * self.prior_var)
        return mean, np.sqrt(var)[:, None] * self.y_scale

    def exact_var(self, K: F64) -> F64:
        """``prior - |L^-1 k|^2`` per row of ``K``, clipped at 0."""
        quad = np.zeros(K.shape[0])
        Kb = K.astype(self.blocks[0].dtype, copy=False)
        for B in self.blocks:  # v = L^-1 k*, one row block at a time (gemv for one tick), |v|^2 in float64
            if K.shape[0] == 1:
                v1 = (B @ Kb[0, : B.shape[1]]).astype(np.float64)
                quad[0] += float(v1 @ v1)
            else:
                v = (Kb[:, : B.shape[1]] @ B.T).astype(np.float64)
                quad += (v * v).sum(1)
        out: F64 = np.maximum(self.prior_var - quad, 0.0)
        return out

    def var_bounds(self, K: F64, r: int) -> tuple[F64, F64]:
        """The interval ``[lo, hi]`` holding each row's variance, from the top ``r`` stored eigenvectors."""
        assert self.eig_vectors is not None
        C = K @ self.eig_vectors[:r].T
        return self._interval((K * K).sum(1), (C * C / self.eig_values[:r]).sum(1), (C * C).sum(1), r)

    def _interval(self, kk: F64, q: F64, cc: F64, r: int) -> tuple[F64, F64]:
        """The variance interval from ``|k|^2``, ``q_r`` and ``|c|^2`` over the top ``r`` eigenvectors."""
        res = np.maximum(kk - cc, 0.0)
        nxt = float(self.eig_values[r]) if r < self.eig_values.shape[0] else math.inf
        lo = self.prior_var - q - res / self.eig_floor
        hi = self.prior_var - q - res / nxt
        return np.maximum(lo, 0.0), np.maximum(hi, 0.0)

    def bounded_var(self, K: F64, limit: float) -> tuple[F64, npt.NDArray[np.intp]]:
        """Per row of ``K``, a variance that is on the same side of ``limit`` as the exact one and never below
        it (the upper bound where the bounds decide, else the exact variance), and the eigenvectors each row
        used (``-1``: the exact path)."""
        assert self.eig_vectors is not None
        m = K.shape[0]
        out = np.empty(m)
        used = np.full(m, -1, dtype=np.intp)
        margin = DECISION_MARGIN * self.prior_var
        q, cc, kk = np.zeros(m), np.zeros(m), (K * K).sum(1)
        rows = np.arange(m)
        r_max = self.eig_vectors.shape[0]
        r = 0
        r_min = min(STD_MIN_VECTORS, r_max)
        while rows.size:
            lo, hi = self._interval(kk[rows], q[rows], cc[rows], r)
            done = ((hi < limit - margin) | (lo > limit + margin)) & (r >= r_min)
            out[rows[done]], used[rows[done]] = hi[done], r
            rows = rows[~done]
            if not rows.size or r == r_max:
                break
            b = min(r + EIG_CHUNK, r_max)
            C = K[rows] @ self.eig_vectors[r:b].T
            q[rows] += (C * C / self.eig_values[r:b]).sum(1)
            cc[rows] += (C * C).sum(1)
            r = b
        if rows.size:
            out[rows] = self.exact_var(K[rows])
        return out, used


class Trees(Head):
    """Tree ensembles as flat node arrays; leaves point to themselves so a fixed number of steps reaches
    them."""

    def __init__(self, spec: Mapping[str, Any], arrays: Arrays) -> None:
        self.feature = _get(arrays, "feature", 1, "iu").astype(np.intp)
        self.threshold = _get(arrays, "threshold", 1)
        self.left = _get(arrays, "left", 1, "iu").astype(np.intp)
        self.right = _get(arrays, "right", 1, "iu").astype(np.intp)
        self.missing_left = _get(arrays, "missing_left", 1, "bui").astype(bool)
        self.value = _get(arrays, "value", 2)
        self.roots = _get(arrays, "roots", 1, "iu").astype(np.intp)
        self.base = _get(arrays, "base", 1)
        n_nodes = self.feature.shape[0]
        for name in ("threshold", "left", "right", "missing_left"):
            if getattr(self, name).shape != (n_nodes,):
                raise _bad(f"trees: {name} has the wrong length")
        if self.value.shape[0] != n_nodes or self.base.shape != (self.value.shape[1],):
            raise _bad("trees: value/base do not match the nodes")
        for idx in (self.left, self.right, self.roots):
            if idx.size and (idx.min() < 0 or idx.max() >= n_nodes):
                raise _bad("trees: node index out of range")
        self.n_in = int(spec["n_in"])
        if self.feature.size and self.feature.max() >= self.n_in:
            raise _bad("trees: feature index out of range")
        self.n_out = self.value.shape[1]
        self.depth = int(spec["max_depth"])
        self.combine = str(spec["combine"])
        if self.combine not in ("mean", "sum"):
            raise _bad(f"trees: unknown combine {self.combine!r}")
        self.scale = float(spec.get("scale", 1.0))
        self.float32 = spec.get("input_dtype") == "float32"

    def __call__(self, X: F64, with_std: bool, max_std_share: float | None = None) -> tuple[F64, F64 | None]:
        Xc = X.astype(np.float32).astype(np.float64) if self.float32 else X
        n = Xc.shape[0]
        node = np.broadcast_to(self.roots, (n, self.roots.shape[0])).copy()
        rows = np.arange(n)[:, None]
        for _ in range(self.depth):
            x = Xc[rows, self.feature[node]]
            go_left = np.where(np.isnan(x), self.missing_left[node], x <= self.threshold[node])
            node = np.where(go_left, self.left[node], self.right[node])
        leaf = self.value[node]  # (n, T, k)
        total = leaf.mean(axis=1) if self.combine == "mean" else leaf.sum(axis=1)
        return self.base + self.scale * total, None


STEPS: dict[str, type[Step]] = {"take": Take, "scan_encoder": ScanEncoder, "standardize": Standardize}
HEADS: dict[str, type[Head]] = {
    "linear": Linear,
    "kernel": KernelExpansion,
    "gp": GaussianProcess,
    "trees": Trees,
}


@dataclass(frozen=True)
class Program:
    """The steps then the heads; ``run`` maps features ``(n, d)`` to outputs and std ``(n, k)``."""

    steps: tuple[Step, ...]
    heads: tuple[Head, ...]
    n_in: int
    n_out: int

    @property
    def has_std(self) -> bool:
        return any(h.has_std for h in self.heads)

    def prior_std(self) -> F64:
        """Per output, the head's std before any data (NaN where it has no std)."""
        return np.concatenate([h.prior_std() for h in self.heads])

    def run(self, X: F64, with_std: bool = True, max_std_share: float | None = None) -> tuple[F64, F64 | None]:
        """Outputs ``(n, k)`` and, where a head has one, the standard deviation ``(n, k)`` (NaN elsewhere).
        With ``max_std_share``, a head may report a std that only overstates, and still decides
        ``std > max_std_share * prior_std()`` as its exact std does (see :class:`GaussianProcess`)."""
        Z = np.asarray(X, dtype=np.float64)
        for step in self.steps:
            Z = step(Z)
        means: list[F64] = []
        stds: list[F64] = []
        for head in self.heads:
            m, s = head(Z, with_std, max_std_share)
            means.append(m)
            stds.append(np.full_like(m, np.nan) if s is None else s)
        mean = np.hstack(means)
        return mean, (np.hstack(stds) if with_std and self.has_std else None)


def build_program(pipeline: Mapping[str, Any], arrays: Mapping[str, Arrays]) -> Program:
    """Build the program from the manifest's ``pipeline`` and the loaded arrays of each file."""
    steps: list[Step] = []
    heads: list[Head] = []
    width = int(pipeline["n_features_in"])
    n_in = width
    for kind, table, out in (("steps", STEPS, steps), ("heads", HEADS, heads)):
        for spec in pipeline[kind]:
            op = spec.get("op")
            if op not in table:
                raise _bad(f"unknown {kind[:-1]} op {op!r} (known: {sorted(table)})")
            built = table[op](spec, arrays[spec["file"]])
            if built.n_in != width:
                raise _bad(f"{op} expects {built.n_in} features but receives {width}")
            out.append(built)  # type: ignore[arg-type]
            if kind == "steps":
                width = built.n_out
    if not heads:
        raise _bad("the pipeline has no model head")
    n_out = sum(h.n_out for h in heads)
    if n_out != int(pipeline["n_outputs"]):
        raise _bad(f"the heads give {n_out} outputs, the manifest says {pipeline['n_outputs']}")
    return Program(tuple(steps), tuple(heads), n_in, n_out)
