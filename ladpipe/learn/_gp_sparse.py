"""The projected-process posterior behind :meth:`ladpipe.learn.gp.GaussianProcess.condition`: numpy + scipy.

Private to ``gp.py``. A GP whose hyper-parameters were fitted on m rows Z conditions on all n training rows X
through Z as inducing points (the DTC predictive, which the VFE bound shares). With K.. the kernel at the
fitted hyper-parameters, Lambda = diag(noise / w) and S = Kzz + Kzx Lambda^-1 Kxz::

    mean(x) = k(x, Z) alpha,   alpha = S^-1 Kzx Lambda^-1 y
    var(x)  = k(x, x) - k^T (Kzz^-1 - S^-1) k,   k = k(Z, x)        (latent f, noise excluded)

It is the exact GP's posterior when Z = X (then Kzz^-1 - S^-1 = (K + Lambda)^-1). Both are computed in the
whitened basis of Lz (Kzz = Lz Lz^T): V = Lz^-1 Kzx, Q = V Lambda^-1 V^T, I + Q = C C^T (eigenvalues >= 1,
so C is always well conditioned), alpha = Lz^-T (I + Q)^-1 V Lambda^-1 y and
Kzz^-1 - S^-1 = Lz^-T Q (I + Q)^-1 Lz^-1, never as the difference of two inverses. X streams through in row
blocks: O(n m) memory for none of it at once, O(n m^2) work.

The variance has the exact GP's form ``prior - |L^-1 k|^2`` with ``L L^T = A = (Kzz^-1 - S^-1)^-1``, so the
estimator's predict, the artifact exporter and the wheelchair's GP head take either posterior unchanged.
:func:`std_factor` builds that L from an eigendecomposition of Q (A = H H^T, H = Lz U diag(sqrt((1 + q) / q)))
and a QR of H^T; it is only needed for the std, so the estimator builds it on first use (the sweep scores means).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import linalg
from scipy.linalg import blas

from ladpipe.arrays import F64

__all__ = ["SparsePosterior", "jittered_cholesky", "projected_posterior", "std_factor"]


_BLOCK_ELEMENTS = 1 << 22  # k(Z, x) block: m x (this / m) doubles (32 MiB)
_JITTER_TRIES = 8
#: Diagonal added to Kzz, relative to the signal variance: Kzz has no noise term, and with long lengthscales it
#: factors (barely) while Lz^-1 amplifies rounding past every digit; this bounds cond(Kzz) to about m / 1e-6, as
#: the noise floor bounds the exact GP's (``gp._NOISE_FLOOR``).
KZZ_JITTER = 1e-6
#: Smallest eigenvalue of Q kept in :func:`std_factor`: a direction the data do not inform at all (q = 0) would
#: make A infinite there; at this floor its variance reduction is under 1e-12 of the prior, and A stays finite.
_Q_FLOOR = 1e-12


@dataclass(frozen=True)
class SparsePosterior:
    """What :func:`projected_posterior` returns: ``Lz`` (m, m) lower with ``Lz Lz^T = Kzz + jitter I``, the
    whitened data precision ``Q`` (m, m), ``alpha`` (m, k) for the mean, and the jitter added to Kzz."""

    Lz: F64
    Q: F64
    alpha: F64
    jitter: float


def jittered_cholesky(A: F64, *, first: float, step: float, what: str, fix: str) -> tuple[F64, float]:
    """Lower Cholesky factor of A + j I and the jitter j: ``first``, then on each failure escalated 10x from
    ``step`` (``max(step, 10 j)``), at most ``_JITTER_TRIES`` times; then a ValueError naming ``what``, with
    ``fix``. A's diagonal is raised in place (no second n x n matrix): on return A holds A + j I. The exact GP's
    fitted factor and the inducing points' Kzz both come from here."""
    added, j = 0.0, first
    for _ in range(_JITTER_TRIES + 1):
        A[np.diag_indices_from(A)] += j - added
        added = j
        try:
            return linalg.cholesky(A, lower=True, check_finite=False), added
        except linalg.LinAlgError:
            j = max(step, j * 10.0)
    raise ValueError(f"{what} is not positive definite even with jitter; {fix}")


def projected_posterior(Zs: F64, Xs: F64, Y: F64, w: F64, *, signal_var: float, noise_var: float,
                        kernel: Callable[[F64, F64, F64], F64], jitter: float = KZZ_JITTER,
                        step: float = 1e-8) -> SparsePosterior:
    """The posterior through inducing points ``Zs`` (m, d) on rows ``Xs`` (n, d), both divided by the
    lengthscales, normalised targets ``Y`` (n, k) and weights ``w`` (n,, positive; noise ``noise_var / w``).
    ``kernel(A, B, sq_b)``: k(A, B) of such inputs (``sq_b``: B's squared row norms), the signal variance
    ``signal_var`` included (the GP passes its own kernel, so this module needs nothing of it).

    ``jitter`` (relative to ``signal_var``) is added to Kzz's diagonal; if its Cholesky still fails, the jitter
    escalates by 10x from ``step`` (also relative).
    """
    m, n = Zs.shape[0], Xs.shape[0]
    sq_z = (Zs * Zs).sum(1)
    Lz, added = jittered_cholesky(kernel(Zs, Zs, sq_z), first=jitter * signal_var,
                                  step=max(step, jitter) * signal_var, what="the inducing points' kernel matrix",
                                  fix="try a larger jitter")
    sq_x = (Xs * Xs).sum(1)
    Q = np.zeros((m, m), order="F")
    b = np.zeros((m, Y.shape[1]))
    block = max(1, _BLOCK_ELEMENTS // max(m, 1))
    for start in range(0, n, block):
        stop = min(start + block, n)
        Kzx = kernel(Zs, Xs[start:stop], sq_x[start:stop])
        V = linalg.solve_triangular(Lz, Kzx, lower=True, overwrite_b=True, check_finite=False)
        prec = w[start:stop] / noise_var
        b += V @ (Y[start:stop] * prec[:, None])
        V *= np.sqrt(prec)[None, :]
        Q = blas.dsyrk(1.0, V, beta=1.0, c=Q, lower=1, overwrite_c=1)  # lower triangle of Q += V V^T
    Q = np.tril(Q) + np.tril(Q, -1).T
    IQ = Q.copy()
    IQ[np.diag_indices(m)] += 1.0
    C = linalg.cholesky(IQ, lower=True, check_finite=False)
    alpha = linalg.solve_triangular(Lz, linalg.cho_solve((C, True), b, check_finite=False), lower=True,
                                    trans="T", check_finite=False)
    return SparsePosterior(Lz=Lz, Q=np.ascontiguousarray(Q), alpha=np.ascontiguousarray(alpha), jitter=added)


def std_factor(Lz: F64, Q: F64) -> F64:
    """Lower-triangular L with ``L L^T = (Kzz^-1 - S^-1)^-1`` (diagonal positive), so that the latent variance
    is ``prior - |L^-1 k|^2`` as for the exact GP. Eigenvalues of Q below ``_Q_FLOOR`` are raised to it."""
    q, U = linalg.eigh(Q, check_finite=False)
    q = np.maximum(q, _Q_FLOOR)
    H = (Lz @ U) * np.sqrt((1.0 + q) / q)[None, :]
    R = linalg.qr(H.T, mode="r", check_finite=False)[0]
    L = np.ascontiguousarray(R.T)
    L *= np.where(np.diag(L) < 0.0, -1.0, 1.0)[None, :]
    return L

