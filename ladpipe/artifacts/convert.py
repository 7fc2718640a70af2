"""Fitted estimators to the runtime's numpy ops: each family becomes an op spec plus plain arrays.

A converter takes a fitted estimator and the number of features it receives, and returns a list of
``(spec, arrays)`` pairs (a transform may vanish; a multi-output wrapper gives one head per output).
Supported:
ladpipe's reducers (FullScan, SubSample, NoScan, ScanPCA, Autoencoder) and GP, scikit-learn's StandardScaler
and
PCA, linear models, SVR, Gaussian processes, decision trees, random forests / extra trees, gradient boosting
and
histogram gradient boosting, and MultiOutputRegressor. Anything else is refused by name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from ladpipe.arrays import F64
from ladpipe.errors import UsageError

__all__ = ["Converted", "convert_model", "convert_pipeline", "convert_transform"]

Converted = tuple[dict[str, Any], dict[str, npt.NDArray[Any]]]
#: Rows of ``L^-1`` per stored block for the GP's standard deviation (bounded temporaries at predict time).
GP_BLOCK_ROWS = 512
#: Relative allowance under a projected GP's eigenvalue floor (see ``_eigen``): far above rounding, and far too
#: small to loosen the bounds that use it.
_PROJECTED_FLOOR_SLACK = 1e-8
#: Top eigenvectors of the GP's ``A = K + noise`` stored for the fallback's bounded std
#: (``ladpipe.runtime.ops.GaussianProcess``): enough that the bounds decide almost every tick.
GP_EIG_VECTORS = 256


def _f64(a: Any) -> F64:
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64))


def _name(est: object) -> str:
    return f"{type(est).__module__}.{type(est).__qualname__}"


def _refuse(est: object, what: str = "cannot be exported") -> UsageError:
    return UsageError(
        f"{_name(est)} {what}", fix="use a reducer/model family listed in ladpipe.artifacts.convert"
    )


# ----------------------------------------------------------------------------------------------------- transf
def convert_transform(est: Any, n_in: int) -> list[Converted]:  # noqa: PLR0911  one return per family
    """Specs for one fitted transformer receiving ``n_in`` features."""
    if est is None or (isinstance(est, str) and est == "passthrough"):
        return []
    cls = type(est).__name__
    if hasattr(est, "indices_") and hasattr(est, "n_scan_"):  # FullScan, SubSample, NoScan
        n_scan = int(est.n_scan_)
        cols = np.concatenate(
            [np.asarray(est.indices_, dtype=np.int64), np.arange(n_scan, n_in, dtype=np.int64)]
        )
        if np.array_equal(cols, np.arange(n_in)):
            return []
        return [({"op": "take", "n_in": n_in, "estimator": _name(est)}, {"columns": cols})]
    if (
        hasattr(est, "weights_")
        and hasattr(est, "biases_")
        and hasattr(est, "scale_")
        and hasattr(est, "n_scan_")
    ):
        arrays: dict[str, npt.NDArray[Any]] = {
            "divide": np.asarray(float(est.scale_)),
            "shift": np.zeros(int(est.n_scan_)),
        }
        for i, (W, b) in enumerate(zip(est.weights_, est.biases_, strict=True)):
            arrays[f"W{i}"], arrays[f"b{i}"] = _f64(W), _f64(b)
        spec = {
            "op": "scan_encoder",
            "n_in": n_in,
            "n_scan": int(est.n_scan_),
            "activations": ["sigmoid"] * len(est.weights_),
            "estimator": _name(est),
        }
        return [(spec, arrays)]
    if hasattr(est, "components_") and hasattr(est, "mean_") and hasattr(est, "n_scan_"):  # ScanPCA
        spec = {
            "op": "scan_encoder",
            "n_in": n_in,
            "n_scan": int(est.n_scan_),
            "activations": ["identity"],
            "estimator": _name(est),
        }
        return [(spec, _projection(est.mean_, np.asarray(est.components_).T))]
    if cls == "StandardScaler":  # both arrays always (zeros / ones where unused): the runtime requires them
        centred = est.mean_ is not None and est.with_mean
        scaled = est.scale_ is not None and est.with_std
        if not (centred or scaled):
            return []
        arrays = {
            "mean": _f64(est.mean_) if centred else np.zeros(n_in),
            "scale": _f64(est.scale_) if scaled else np.ones(n_in),
        }
        return [({"op": "standardize", "n_in": n_in, "estimator": _name(est)}, arrays)]
    if cls == "PCA":
        W = np.asarray(est.components_).T
        if est.whiten:
            W = W / np.sqrt(est.explained_variance_)
        spec = {
            "op": "scan_encoder",
            "n_in": n_in,
            "n_scan": n_in,
            "activations": ["identity"],
            "estimator": _name(est),
        }
        return [(spec, _projection(est.mean_, W))]
    raise _refuse(est)


def _projection(mean: Any, W: Any) -> dict[str, npt.NDArray[Any]]:
    """The arrays of a one-layer identity scan encoder ``(x - mean) @ W`` (every array the runtime requires)."""
    W = _f64(W)
    return {"shift": _f64(mean), "divide": np.asarray(1.0), "W0": W, "b0": np.zeros(W.shape[1])}


# --------------------------------------------------------------------------------------------------------- mo
def _linear(est: Any, n_in: int) -> list[Converted]:
    coef = np.atleast_2d(_f64(est.coef_))
    intercept = np.broadcast_to(np.atleast_1d(_f64(est.intercept_)), (coef.shape[0],)).copy()
    return [({"op": "linear", "estimator": _name(est)}, {"coef": coef, "intercept": intercept})]


def _svr(est: Any, n_in: int) -> list[Converted]:
    kernel = est.kernel
    if not isinstance(kernel, str) or kernel == "precomputed":
        raise _refuse(est, f"with kernel {kernel!r} cannot be exported")
    spec = {
        "op": "kernel",
        "kernel": kernel,
        "gamma": float(est._gamma),
        "coef0": float(est.coef0),
        "degree": float(est.degree),
        "estimator": _name(est),
    }
    arrays = {
        "support": _f64(est.support_vectors_),
        "dual": _f64(est.dual_coef_).T.copy(),
        "intercept": np.atleast_1d(_f64(est.intercept_)),
    }
    return [(spec, arrays)]


def _linv_blocks(L: F64) -> dict[str, F64]:
    from scipy.linalg import solve_triangular

    n = L.shape[0]
    Linv = solve_triangular(L, np.eye(n), lower=True)
    return {
        f"linv_{i:03d}": np.ascontiguousarray(Linv[start : start + GP_BLOCK_ROWS, : start + GP_BLOCK_ROWS])
        for i, start in enumerate(range(0, n, GP_BLOCK_ROWS))
    }


def _eigen(L: F64, signal_var: float, projected: bool = False) -> tuple[dict[str, F64], dict[str, Any]]:
    """The arrays and spec keys of the GP's bounded std: ``A = L L^T``'s top eigenvectors (rows of
    ``eig_vectors``), its top eigenvalues descending (one more than the vectors, for the bound past them)
    and ``eig_floor``, a lower bound on all its eigenvalues: ``A = K + D`` with ``K`` positive semi-definite
    and ``D`` the diagonal noise, so every eigenvalue is at least ``min(D) = min(diag A) - signal_var``,
    less a rounding allowance for ``K``'s tiny negative eigenvalues. Nothing when that floor is not
    positive (a noise-free GP: its std stays exact). A ``projected`` GP (conditioned through inducing points,
    :mod:`ladpipe.learn._gp_sparse`) has an A that is not kernel plus noise: its floor is the inverse of the
    largest eigenvalue of ``A^-1 = L^-T L^-1`` (bounded, so computed to a high relative precision), less a
    relative allowance of ``_PROJECTED_FLOOR_SLACK`` (A's smallest eigenvalue computed from ``L L^T`` agreed to
    3e-11 on the tests' fits)."""
    from scipy.linalg import eigh, eigvalsh, solve_triangular

    n = L.shape[0]
    A = L @ L.T
    diag = np.diag(A)
    allowance = 16 * n * np.finfo(np.float64).eps
    if projected:
        M = solve_triangular(L, np.eye(n), lower=True, check_finite=False)
        top = float(eigvalsh(M.T @ M, subset_by_index=[n - 1, n - 1], check_finite=False)[0])
        floor = 1.0 / (top * (1.0 + _PROJECTED_FLOOR_SLACK)) if top > 0 else 0.0
    else:
        floor = float(diag.min() - signal_var - allowance * diag.max())
    if not floor > 0:
        return {}, {}
    r = min(GP_EIG_VECTORS, n)
    k = min(r + 1, n)
    mu, U = eigh(A, subset_by_index=[n - k, n - 1])  # ascending: the top k
    mu, U = mu[::-1], U[:, ::-1]
    floor = min(floor, float(mu[-1]))
    arrays = {"eig_vectors": np.ascontiguousarray(U[:, :r].T), "eig_values": np.ascontiguousarray(mu)}
    return arrays, {"eig_floor": floor}


def _sk_gp_kernel(kernel: Any) -> tuple[str, F64, float, float]:
    from sklearn.gaussian_process import kernels as K  # noqa: N812

    noise = 0.0
    if isinstance(kernel, K.Sum):
        parts = [kernel.k1, kernel.k2]
        whites = [p for p in parts if isinstance(p, K.WhiteKernel)]
        if len(whites) != 1:
            raise UsageError(f"GP kernel {kernel} cannot be exported", fix="use C * Matern/RBF + WhiteKernel")
        noise = float(whites[0].noise_level)
        kernel = next(p for p in parts if p is not whites[0])
    signal = 1.0
    if isinstance(kernel, K.Product):
        consts = [p for p in (kernel.k1, kernel.k2) if isinstance(p, K.ConstantKernel)]
        if len(consts) != 1:
            raise UsageError(f"GP kernel {kernel} cannot be exported", fix="use C * Matern/RBF + WhiteKernel")
        signal = float(consts[0].constant_value)
        kernel = kernel.k2 if kernel.k1 is consts[0] else kernel.k1
    if isinstance(kernel, K.Matern):
        names = {0.5: "matern12", 1.5: "matern32", 2.5: "matern52"}
        if float(kernel.nu) not in names:
            raise UsageError(f"Matern nu={kernel.nu} cannot be exported", fix="use nu 0.5, 1.5 or 2.5")
        name = names[float(kernel.nu)]
    elif isinstance(kernel, K.RBF):
        name = "rbf"
    else:
        raise UsageError(f"GP kernel {kernel} cannot be exported", fix="use C * Matern/RBF + WhiteKernel")
    return name, np.atleast_1d(_f64(kernel.length_scale)), signal, noise


def _sk_gp(est: Any, n_in: int) -> list[Converted]:
    name, ls, signal, noise = _sk_gp_kernel(est.kernel_)
    alpha = _f64(est.alpha_).reshape(est.X_train_.shape[0], -1)
    k = alpha.shape[1]
    arrays: dict[str, npt.NDArray[Any]] = {
        "X_train": _f64(est.X_train_),
        "alpha": alpha,
        "lengthscale": ls,
        "y_mean": np.broadcast_to(np.atleast_1d(_f64(est._y_train_mean)), (k,)).copy(),
        "y_scale": np.broadcast_to(np.atleast_1d(_f64(est._y_train_std)), (k,)).copy(),
    }
    blocks = _linv_blocks(_f64(est.L_))
    eig_arrays, eig_spec = _eigen(_f64(est.L_), signal)
    arrays.update(blocks)
    arrays.update(eig_arrays)
    spec = {
        "op": "gp",
        "kernel": name,
        "signal_var": signal,
        "noise_var": noise,
        "std_noise_var": noise,
        "std_blocks": len(blocks),
        **eig_spec,
        "estimator": _name(est),
    }
    return [(spec, arrays)]


def _ladpipe_gp(est: Any, n_in: int) -> list[Converted]:
    alpha = _f64(est.alpha_).reshape(est.X_train_.shape[0], -1)
    k = alpha.shape[1]
    kernel = str(getattr(est, "kernel_name_", getattr(est, "kernel", "matern32"))).lower().replace("_", "")
    kernel = {"matern": "matern32", "se": "rbf", "sqexp": "rbf", "squaredexponential": "rbf"}.get(
        kernel, kernel
    )
    noise = float(est.noise_var_)
    arrays: dict[str, npt.NDArray[Any]] = {
        "X_train": _f64(est.X_train_),
        "alpha": alpha,
        "lengthscale": np.atleast_1d(_f64(est.lengthscale_)),
        "y_mean": np.broadcast_to(np.atleast_1d(_f64(est.y_mean_)), (k,)).copy(),
        "y_scale": np.broadcast_to(np.atleast_1d(_f64(est.y_scale_)), (k,)).copy(),
    }
    blocks = _linv_blocks(_f64(est.L_))
    eig_arrays, eig_spec = _eigen(_f64(est.L_), float(est.signal_var_), projected=bool(getattr(est, "sparse_", False)))
    arrays.update(blocks)
    arrays.update(eig_arrays)
    # ladpipe's GP reports the latent function's std (noise excluded) and uses the expanded distance.
    spec = {
        "op": "gp",
        "kernel": kernel,
        "signal_var": float(est.signal_var_),
        "noise_var": noise,
        "std_noise_var": 0.0,
        "std_blocks": len(blocks),
        **eig_spec,
        "distance": "expanded",
        "estimator": _name(est),
    }
    return [(spec, arrays)]


def _flatten_sk_trees(trees: list[Any], n_out: int) -> tuple[dict[str, npt.NDArray[Any]], int]:
    parts: dict[str, list[npt.NDArray[Any]]] = {
        k: [] for k in ("feature", "threshold", "left", "right", "missing_left", "value")
    }
    roots: list[int] = []
    offset = 0
    depth = 0
    for tree in trees:
        t = tree.tree_
        n = t.node_count
        idx = np.arange(n, dtype=np.int64)
        leaf = t.children_left < 0
        parts["left"].append(np.where(leaf, idx, t.children_left) + offset)
        parts["right"].append(np.where(leaf, idx, t.children_right) + offset)
        parts["feature"].append(np.where(leaf, 0, t.feature).astype(np.int64))
        parts["threshold"].append(np.where(leaf, 0.0, t.threshold))
        missing = getattr(t, "missing_go_to_left", np.zeros(n, dtype=np.uint8))
        parts["missing_left"].append(np.asarray(missing, dtype=np.uint8))
        parts["value"].append(t.value[:, :n_out, 0].reshape(n, n_out))
        roots.append(offset)
        offset += n
        depth = max(depth, int(t.max_depth))
    arrays = {k: np.ascontiguousarray(np.concatenate(v)) for k, v in parts.items()}
    arrays["value"] = _f64(arrays["value"])
    arrays["threshold"] = _f64(arrays["threshold"])
    arrays["roots"] = np.asarray(roots, dtype=np.int64)
    return arrays, depth


def _forest(est: Any, n_in: int) -> list[Converted]:
    trees = list(getattr(est, "estimators_", [est]))
    n_out = int(getattr(est, "n_outputs_", 1))
    arrays, depth = _flatten_sk_trees(trees, n_out)
    arrays["base"] = np.zeros(n_out)
    spec = {
        "op": "trees",
        "n_in": n_in,
        "combine": "mean",
        "scale": 1.0,
        "max_depth": depth,
        "input_dtype": "float32",
        "estimator": _name(est),
    }
    return [(spec, arrays)]


def _gboost(est: Any, n_in: int) -> list[Converted]:
    if est.estimators_.shape[1] != 1:
        raise _refuse(est, "with several trees per stage cannot be exported")
    arrays, depth = _flatten_sk_trees(list(est.estimators_[:, 0]), 1)
    if est.init_ == "zero":
        base = np.zeros(1)
    else:
        base = np.atleast_1d(_f64(est.init_.predict(np.zeros((1, n_in))))).reshape(1)
    arrays["base"] = base
    spec = {
        "op": "trees",
        "n_in": n_in,
        "combine": "sum",
        "scale": float(est.learning_rate),
        "max_depth": depth,
        "input_dtype": "float32",
        "estimator": _name(est),
    }
    return [(spec, arrays)]


def _hist_gboost(est: Any, n_in: int) -> list[Converted]:
    parts: dict[str, list[npt.NDArray[Any]]] = {
        k: [] for k in ("feature", "threshold", "left", "right", "missing_left", "value")
    }
    roots: list[int] = []
    offset = 0
    depth = 0
    for iteration in est._predictors:
        if len(iteration) != 1:
            raise _refuse(est, "with several trees per iteration cannot be exported")
        nodes = iteration[0].nodes
        if np.any(nodes["is_categorical"]):
            raise _refuse(est, "with categorical splits cannot be exported")
        n = nodes.shape[0]
        idx = np.arange(n, dtype=np.int64)
        leaf = nodes["is_leaf"].astype(bool)
        parts["left"].append(np.where(leaf, idx, nodes["left"].astype(np.int64)) + offset)
        parts["right"].append(np.where(leaf, idx, nodes["right"].astype(np.int64)) + offset)
        parts["feature"].append(np.where(leaf, 0, nodes["feature_idx"]).astype(np.int64))
        parts["threshold"].append(np.where(leaf, 0.0, nodes["num_threshold"]).astype(np.float64))
        parts["missing_left"].append(nodes["missing_go_to_left"].astype(np.uint8))
        parts["value"].append(nodes["value"].astype(np.float64).reshape(n, 1))
        roots.append(offset)
        offset += n
        depth = max(depth, int(nodes["depth"].max()))
    arrays = {k: np.ascontiguousarray(np.concatenate(v)) for k, v in parts.items()}
    arrays["roots"] = np.asarray(roots, dtype=np.int64)
    arrays["base"] = np.atleast_1d(_f64(est._baseline_prediction)).reshape(1)
    spec = {
        "op": "trees",
        "n_in": n_in,
        "combine": "sum",
        "scale": 1.0,
        "max_depth": depth,
        "input_dtype": "float64",
        "estimator": _name(est),
    }
    return [(spec, arrays)]


def _multi(est: Any, n_in: int) -> list[Converted]:
    return [head for sub in est.estimators_ for head in convert_model(sub, n_in)]


_MODELS: dict[str, Callable[[Any, int], list[Converted]]] = {
    "SVR": _svr,
    "NuSVR": _svr,
    "GaussianProcessRegressor": _sk_gp,
    "DecisionTreeRegressor": _forest,
    "ExtraTreeRegressor": _forest,
    "RandomForestRegressor": _forest,
    "ExtraTreesRegressor": _forest,
    "GradientBoostingRegressor": _gboost,
    "HistGradientBoostingRegressor": _hist_gboost,
    "MultiOutputRegressor": _multi,
}


def convert_model(est: Any, n_in: int) -> list[Converted]:
    """Head specs for the fitted final estimator receiving ``n_in`` features."""
    for cls in type(est).__mro__:
        if cls.__name__ in _MODELS:
            return _MODELS[cls.__name__](est, n_in)
    if all(hasattr(est, a) for a in ("X_train_", "alpha_", "L_", "lengthscale_", "signal_var_", "y_mean_")):
        return _ladpipe_gp(est, n_in)
    inner = getattr(est, "estimator_", None) or getattr(est, "model_", None)
    if inner is not None and inner is not est:
        return convert_model(inner, n_in)
    if hasattr(est, "coef_") and hasattr(est, "intercept_"):
        return _linear(est, n_in)
    raise _refuse(est)


def _flatten(est: Any) -> list[Any]:
    if type(est).__name__ == "Pipeline":
        return [leaf for _, sub in est.steps for leaf in _flatten(sub)]
    return [] if est is None or (isinstance(est, str) and est == "passthrough") else [est]


def convert_pipeline(pipe: Any, n_in: int) -> tuple[list[Converted], list[Converted]]:
    """(transform specs, head specs) for a fitted ``Pipeline`` (nested ones flattened) or a bare model."""
    *transforms, final = _flatten(pipe)
    steps: list[Converted] = []
    width = n_in
    for est in transforms:
        steps.extend(convert_transform(est, width))
        width = int(np.asarray(est.transform(np.zeros((1, width)))).shape[1])
    if not hasattr(final, "predict"):
        raise _refuse(final, "is not a model: a pipeline must end in one")
    return steps, convert_model(final, width)
