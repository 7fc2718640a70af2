"""The marginal-likelihood fit behind :class:`ladpipe.learn.gp.GaussianProcess`: float64 on the CPU.

Private to ``gp.py``, which imports this module inside ``fit`` so that importing ``ladpipe.learn.gp`` (and the
wheelchair runtime) never imports torch. torch provides the optimiser of the subset stages
(``torch.optim.LBFGS``, strong Wolfe); the loss and its gradient are numpy, and the n x n work is in-place
LAPACK (potrf, potrs, potri) on preallocated Fortran buffers, which copies nothing (torch.linalg's layout copies
and autograd temporaries cost more than the factorisation itself).

The signal variance is profiled out: with Ky = s2 A, A = K0 + r diag(1 / w), beta = A^-1 Y, the best s2 is
sum(Y * beta) / (n k), and theta = [log lengthscale(s), log r]; this removes the s2-lengthscale ridge.

One evaluation = one Cholesky + one inverse from it + O(n^2 d) for the kernel. The gradient with respect to A,
``G = d loss / d A = (k A^-1 - beta beta^T / s2) / (2 n)``, is formed in closed form; with ``M = G * dK0/dD``
(elementwise, D the squared scaled distances) every hyper-parameter gradient is a trace against G or M. For ARD,
D comes from Z = X / l and ``d loss / d Z = 4 (diag(M 1) Z - M Z)``: O(n^2 d) flops, O(n d) memory, never an
n x n x d tensor. An evaluation without the gradient is the Cholesky alone.

The full-size stage (``_polish``) takes projected quasi-Newton steps from the dense inverse Hessian of the
previous stage's L-BFGS memory (the loss is per sample, so the curvature carries over), and its last step
without a gradient: fewer full-size evaluations than L-BFGS, which overshoots the box along flat
irrelevant-lengthscale directions. Its gradients take A^-1 in float32 where a cheap bound on cond(A) allows it
(``_Objective._inverse``); the loss, beta and the fitted factor stay float64, so every accepted point is judged
exactly. The subset stages' L-BFGS keeps float64 gradients (float32 errors are the size of its tolerance).

A subset-stage run of an isotropic kernel ends when its last ``_STALL_EVALS`` evaluations gained under
``stage_tol_nats`` together (Matern iso's pilots creep along the noise floor's face, which L-BFGS's own
``tolerance_change`` never catches); not for ARD, whose pilots still gain slowly.

Bounded log parameters: every evaluation is made at theta projected onto a box (``bounds``, from gp.py: wide,
relative to the data) and, outside it, adds a smooth quadratic exterior penalty
``_PENALTY * |theta - proj(theta)|^2``: inside the box the objective is exactly the marginal likelihood (no
prior), outside it rises, so steps past the box come back (unbounded, irrelevant ARD lengthscales drifted until
a step overflowed). Non-finite results and Cholesky failures are a finite wall, and non-finite curvature memory
is never carried. A point far outside (penalty over ``_FAR``) is rejected without factoring, at the run's best
loss plus the penalty.

Memory traffic: first touch of a fresh n x n buffer costs a large share of a Cholesky under numpy's huge-page
advice (:func:`small_pages` avoids it), so the isotropic RBF objective keeps no D buffer (K comes straight from
the rescaled D0), the best factor is never copied (a gradient-free best point's is still in C, the polish's last
one; one with a gradient is recomputed once at the end, ``_Objective._refactor``), and constant factors are
folded into the traces. The measurements behind each choice are in ``benchmarks/results/gp_engine.md``.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import torch
from scipy.linalg import blas, lapack

__all__ = ["Budget", "Factor", "FitResult", "StageReport", "fit_hyperparameters", "small_pages"]

_LOG_2PI = math.log(2.0 * math.pi)
_JITTER_TRIES = 8  # jitter, 10 x jitter, ... before a point is declared infeasible
_BLOCK = 128  # rows per block when mirroring a triangle (small: the diagonal blocks go through triu temporaries)
_BUDGET_MIN_N = 1000  # Budget's unit: one evaluation on max(n, this) samples (small fits are never cut short)
_ISO_FIRST_RATIO = 8  # ARD starts from the isotropic pilot optimum when features * this > pilot samples
_NEAR_NATS = 0.1  # _polish: a predicted gain under this is taken in one last, gradient-free step
_PENALTY = 1.0  # exterior penalty per squared log unit outside the box (the loss is per sample: O(1))
_FAR = 4.0  # a point whose exterior penalty is above this (2 log units out) is rejected without factoring
_WALL = 1e10  # loss returned (zero gradient) where Ky cannot be factored or a value is not finite
_STALL_EVALS = 5  # a subset-stage run ends when this many evaluations gained under stage_tol_nats together
_F32_COND = 1e9  # the gradient's inverse is float32 where this bounds cond(A) (see _Objective._inverse)


@contextlib.contextmanager
def small_pages() -> Iterator[None]:
    """numpy's transparent-huge-page advice (``madvise(MADV_HUGEPAGE)`` on large arrays) off, then restored.

    Where the machine grants no huge pages, the advice makes the kernel try to compact memory on every first
    touch of a large buffer, several times the cost without it (``benchmarks/results/gp_engine.md``); where huge
    pages are granted the advice may pay off, so it is restored after the fit. A no-op if numpy lacks the
    (private) switch.
    """
    setter = getattr(getattr(getattr(np, "_core", None), "multiarray", None), "_set_madvise_hugepage", None)
    if setter is None:
        yield
        return
    previous = bool(setter(False))
    try:
        yield
    finally:
        setter(previous)


@dataclass(frozen=True)
class Factor:
    """The factorisation at the best point of the final stage: reused as the fitted state."""

    L: npt.NDArray[np.float64]
    alpha: npt.NDArray[np.float64]
    jitter: float
    lml: float


@dataclass
class StageReport:
    """What one fidelity stage (a training subset of ``n`` samples) did."""

    n: int
    runs: int = 0
    evals: int = 0
    iters: int = 0
    seconds: float = 0.0
    best_loss: float = math.inf
    run_losses: list[float] = field(default_factory=list)
    out_of_time: bool = False
    out_of_budget: bool = False
    best_theta: list[float] = field(default_factory=list)
    cost: float = 0.0


class _StopError(Exception):
    """Raised inside the L-BFGS closure once the time budget or the evaluation budget is spent."""


class _StalledError(Exception):
    """Raised inside the L-BFGS closure when a run's last evaluations gained too little (see ``_STALL_EVALS``)."""


@dataclass
class Budget:
    """A deterministic cap on the work, in full-size evaluation equivalents.

    An evaluation on m of the n samples costs about ``(m / n)^3`` (exactly: :func:`_eval_cost`, with n at
    least ``_BUDGET_MIN_N``, so that a fit on a few hundred samples is not cut short); ``limit`` None is
    unbounded. ``reserve`` of the limit is kept for the final (full-size) stage: earlier stages stop
    at ``limit - reserve``.
    """

    limit: float | None = None
    reserve: float = 0.0
    used: float = 0.0

    def allows(self, cost: float, final: bool) -> bool:
        """Whether an evaluation of this cost fits (the first one of a stage always does)."""
        if self.limit is None:
            return True
        cap = self.limit if final else self.limit - self.reserve
        return self.used + cost <= cap + 1e-12


def _eval_cost(m: int, n: int, d: int) -> float:
    """One evaluation on m of n samples with d features, in full-size evaluations: m^2 (m + 4 d) / n^2 (n + 4 d).

    The flops: Cholesky + inverse m^3, the ARD kernel and its gradient about 4 m^2 d (two m x m x d products).
    """
    return (m / n) ** 2 * (m + 4.0 * d) / (n + 4.0 * d)


class _Objective:
    """Negative log marginal likelihood per sample, the signal variance profiled out, on one training subset.

    theta = [log lengthscale(s), log r], r = noise / signal variance (its floor is the box's lower bound).
    With A = K0 + r diag(1 / w) (K0 the unit-variance kernel) and beta = A^-1 Y, the optimal signal variance
    is s2* = sum(Y * beta) / (n k) (clipped to ``s2_bounds``), and the loss is the marginal likelihood at s2*:
    one dimension fewer than optimising s2, and the s2-lengthscale ridge that slowed L-BFGS is gone.
    """

    def __init__(self, X: npt.NDArray[np.float64], Y: npt.NDArray[np.float64], w: npt.NDArray[np.float64], *,
                 kernel: str, ard: bool, jitter: float, deadline: float | None,
                 bounds: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None,
                 s2_bounds: tuple[float, float] = (0.0, math.inf), budget: Budget | None = None,
                 cost: float = 1.0, final: bool = True) -> None:
        self.X = np.ascontiguousarray(X)
        self.lower = None if bounds is None else np.asarray(bounds[0], dtype=np.float64)
        self.upper = None if bounds is None else np.asarray(bounds[1], dtype=np.float64)
        self.Y = np.asfortranarray(Y)
        self.w = w
        self.kernel = kernel
        self.jitter = jitter
        self.deadline = deadline
        self.s2_bounds = s2_bounds
        self.budget = budget
        self.cost = cost
        self.final = final
        self.n, self.k = Y.shape
        n = self.n
        # D (ARD rbf) or 1 + sqrt(3 D) (matern32); isotropic rbf needs none (K comes straight from D0)
        self.D = np.empty((n, n)) if ard or kernel != "rbf" else np.empty((0, 0))
        self.K = np.empty((n, n))  # K0, then M
        self.C = np.empty((n, n))  # A, its Cholesky factor (Fortran view), A^-1, then G
        self.D0: npt.NDArray[np.float64] | None = None
        if not ard:  # isotropic: unscaled distances once, then only rescaled
            self.D0 = np.empty((n, n))
            _sq_dist(self.X, out=self.D0)
        self.evals = 0
        self.stall: int | None = None  # end a run when the last ``stall`` evaluations gained < stall_tol
        self.stall_tol = 0.0
        self._run_history: list[float] = []  # run_best before each counted evaluation of the current run
        self.run_best = math.inf  # best loss of the current run, at run_best_theta
        self.run_best_theta: npt.NDArray[np.float64] | None = None
        self.best_loss = math.inf  # best loss of all runs on this subset, at best_theta
        self.best_theta: npt.NDArray[np.float64] | None = None
        self.best_s2 = 1.0
        self.keep_factor = False  # keep the factor at the best point (final stage: reused by gp.py)
        self._best_c: npt.NDArray[np.float64] | None = None
        self._c_is_best = False  # self.C still holds the factor at the best point (a gradient-free evaluation)
        self._refactor_best = False  # the best point's factor was not kept (an evaluation with a gradient)
        self._best_state: tuple[float, npt.NDArray[np.float64], float, float] | None = None
        self.inverse32 = False  # the gradient's A^-1 may be float32 (see _inverse): set for the polish only
        self._c32: npt.NDArray[np.float32] | None = None  # float32 A^-1 for the gradient (allocated on first use)

    def start_run(self) -> None:
        """Forget the current run's best point (a new start on the same subset)."""
        self.run_best, self.run_best_theta = math.inf, None
        self._run_history = []

    def factor(self) -> Factor | None:
        """The factor of Ky = s2 A at the best point (with ``keep_factor``): L lower, C-ordered, upper zeroed."""
        if self._refactor_best and self.best_theta is not None:
            self._refactor_best = False
            self._c_is_best = self._refactor(self.best_theta)
        if self._c_is_best:
            self._best_c, self.C = self.C, np.empty((0, 0))  # no copy: the objective is done with it
        if self._best_c is None or self._best_state is None:
            return None
        s2, alpha, jitter, lml = self._best_state
        L = self._best_c  # the factor is the lower triangle of its Fortran view, i.e. its upper one, transposed
        _mirror_upper(L)  # in place, block by block: a plain transposed copy of 72 MB cost 0.3 s
        _zero_upper(L)
        L *= math.sqrt(s2)
        self._best_c = None
        return Factor(L, np.ascontiguousarray(alpha), jitter, lml)

    def _refactor(self, theta: npt.NDArray[np.float64]) -> bool:
        """The Cholesky factor at theta (in the box) into self.C again, as its evaluation computed it.

        An evaluation with a gradient overwrites its factor (potri), and copying it away first, in case it stays
        the best, cost a 72 MB copy each (and the first touch of the buffer) at n = 3,000; the polish ends on a
        gradient-free evaluation, which keeps its factor in C, on the benchmark's fits. So the factor of a best
        point with a gradient is recomputed here once, only where it is still the best at the end: the same
        kernel, jitter sequence and LAPACK call give the same bits.
        """
        scale = np.exp(-theta[:-1])
        inv_l2 = float(scale[0]) ** 2
        self._kernel(inv_l2, self.X * scale if self.D0 is None else None)
        return self._factor(math.exp(float(theta[-1])) / self.w) is not None

    def _kernel(self, inv_l2: float, Z: npt.NDArray[np.float64] | None) -> None:
        """K0 (unit variance, noise-free) into self.K; self.D keeps D (rbf) or 1 + r, r = sqrt(3 D) (matern32)."""
        D, K = self.D, self.K
        if self.D0 is not None and self.kernel == "rbf":
            np.multiply(self.D0, -0.5 * inv_l2, out=K)
            np.exp(K, out=K)
            return
        if self.D0 is not None:  # matern32, isotropic: 3 D in one pass
            np.multiply(self.D0, 3.0 * inv_l2, out=D)
        else:
            assert Z is not None
            _sq_dist(Z, out=D)
        if self.kernel == "rbf":
            np.multiply(D, -0.5, out=K)
            np.exp(K, out=K)
        else:
            if self.D0 is None:
                D *= 3.0
            np.sqrt(D, out=D)
            np.negative(D, out=K)
            np.exp(K, out=K)
            D += 1.0
            K *= D  # (1 + r) exp(-r)

    def _factor(self, noise_i: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], float] | None:
        """Cholesky of A = K0 + diag(noise_i) (+ jitter) in self.C; returns (Fortran view of L, jitter) or None."""
        C, n = self.C, self.n
        step = self.jitter
        added = 0.0
        for _ in range(_JITTER_TRIES + 1):
            np.copyto(C, self.K)
            C.reshape(-1)[:: n + 1] += noise_i + added
            c, info = lapack.dpotrf(C.T, lower=1, overwrite_a=1, clean=0)
            if info == 0:
                return c, added
            added, step = step, step * 10.0
        return None

    def evaluate(self, theta: npt.NDArray[np.float64], grad: bool = True
                 ) -> tuple[float, npt.NDArray[np.float64] | None]:
        """(loss, gradient) at theta (gradient None unless ``grad``); raises :class:`_StopError` past a budget."""
        if self.evals > 0 and self.deadline is not None and time.perf_counter() > self.deadline:
            raise _StopError
        if self.budget is not None:
            if self.evals > 0 and not self.budget.allows(self.cost, self.final):
                raise _StopError
            self.budget.used += self.cost
        self.evals += 1
        inner, outside = theta, None
        if self.lower is not None and self.upper is not None:
            inner = np.clip(theta, self.lower, self.upper)
            if (inner != theta).any():
                outside = theta - inner
        penalty = 0.0 if outside is None else _PENALTY * float((outside**2).sum())
        if outside is not None and penalty > _FAR and math.isfinite(self.run_best):
            # Far outside the box (a line search extrapolating along a flat direction): the penalty alone rejects
            # the point, so skip the n^3 work: at least the run's best loss plus the penalty, its gradient.
            if self.budget is not None:
                self.budget.used -= self.cost
            self.evals -= 1
            return self.run_best + penalty, 2.0 * _PENALTY * outside
        if self.stall is not None:
            # A run creeping along the box's face (Matern's noise at its floor: 14 of 29 evaluations on 750
            # samples gained 0.002 nats in all) ends here; L-BFGS's own tolerance_change never saw it (each
            # iteration's line search spent several evaluations crossing the face).
            hist = self._run_history
            if len(hist) > self.stall and hist[-self.stall] - self.run_best < self.stall_tol:
                if self.budget is not None:
                    self.budget.used -= self.cost
                self.evals -= 1
                raise _StalledError
            hist.append(self.run_best)
        scale = np.exp(-inner[:-1])  # 1 / l
        ratio = math.exp(float(inner[-1]))  # the box's lower bound is the floor: no vanishing gradient there
        Z = self.X * scale if self.D0 is None else None
        inv_l2 = float(scale[0]) ** 2
        self._kernel(inv_l2, Z)
        noise_i = ratio / self.w
        if self._c_is_best:  # C is about to be overwritten: save the best factor first
            if self._best_c is None:
                self._best_c = np.empty((self.n, self.n))
            np.copyto(self._best_c, self.C)
            self._c_is_best = False
        # isotropic K0 is finite for a finite lengthscale (D0 finite, >= 0): no pass over it (0.01 s at 3,000)
        finite = math.isfinite(inv_l2) if self.D0 is not None else bool(np.isfinite(self.K).all())
        factored = self._factor(noise_i) if finite else None
        if factored is None:  # infeasible even with jitter: a finite wall (inf makes the line search's t NaN)
            return _WALL, np.zeros_like(theta)
        c, added = factored
        beta, _ = lapack.dpotrs(c, self.Y, lower=1)
        n, k = self.n, self.k
        q = float((self.Y * beta).sum())
        s2 = min(max(q / (n * k), self.s2_bounds[0]), self.s2_bounds[1])
        logdet_half = float(np.log(np.diagonal(c)).sum())
        lml = -0.5 * q / s2 - k * logdet_half - 0.5 * n * k * (math.log(s2) + _LOG_2PI)
        loss = float(-lml / n)
        if not math.isfinite(loss):
            return _WALL, np.zeros_like(theta)
        if loss < self.best_loss and self.keep_factor:  # potri overwrites C: factor() recomputes it (_refactor)
            self._best_c = None  # without a gradient C keeps it, unless a later evaluation overwrites it
            self._c_is_best = not grad
            self._refactor_best = grad
            self._best_state = (s2, beta / s2, added * s2, lml)

        if loss < self.run_best:
            self.run_best, self.run_best_theta = loss, inner.copy()
        if loss < self.best_loss:
            self.best_loss, self.best_theta, self.best_s2 = loss, inner.copy(), s2
        if not grad:
            return loss + penalty, None
        G = self._inverse(c, float(noise_i.min()) + added, float(noise_i.max()) + added, 0.5 * k / n)
        for j in range(k):  # G -= beta beta^T / (2 n s2), in place (G symmetric: its transpose is G)
            blas.dger(-0.5 / (n * s2), beta[:, j], beta[:, j], a=G.T, overwrite_a=1)
        g = np.empty_like(theta)
        g[-1] = float((np.diagonal(G) / self.w).sum()) * ratio
        M = self.K
        M *= G  # M = G * dK0/dD / c: the constant c is folded into the traces below (one pass fewer)
        c_k = -0.5  # rbf: dK0/dD = -K0 / 2
        if self.kernel != "rbf":
            M /= self.D  # matern32: dK0/dD = -1.5 exp(-r) = -1.5 K0 / (1 + r)
            c_k = -1.5
        if self.D0 is not None:  # D = D0 / l^2: d D / d log l = -2 D
            g[0] = -2.0 * c_k * inv_l2 * float(np.vdot(M, self.D0))
        else:
            assert Z is not None
            g_Z = (Z * M.sum(1)[:, None] - M @ Z) * (4.0 * c_k)
            g[:-1] = -(g_Z * Z).sum(0)  # Z = X / l: d Z / d log l = -Z
        if outside is not None:
            g[outside != 0] = 0.0  # the likelihood sees the projection: flat across the box's face
            g += 2.0 * _PENALTY * outside
        if not np.isfinite(g).all():
            return _WALL, np.zeros_like(theta)
        return loss + penalty, g

    def _inverse(self, c: npt.NDArray[np.float64], noise_min: float, noise_max: float, scale: float
                 ) -> npt.NDArray[np.float64]:
        """``scale * A^-1`` into self.C (symmetric, both triangles) from the factor ``c`` (a Fortran view of C).

        Float32 (``spotri``: half the time of ``dpotri``) where cond(A) <= (n + noise_max) / noise_min (the
        kernel's entries are at most 1, so its largest eigenvalue is at most n; A >= noise_min I) is under
        ``_F32_COND``; float64 otherwise. Only the gradient uses it: the loss, beta and the fitted factor stay
        float64. The bound keeps the float32 gradient's error far below the optimiser's tolerance
        (``benchmarks/results/gp_engine.md``).
        """
        C, n = self.C, self.n
        if not self.inverse32 or (n + noise_max) / noise_min > _F32_COND:
            lapack.dpotri(c, lower=1, overwrite_c=1)  # A^-1: lower of the Fortran view = upper of C
            _mirror_upper(C)
            C *= scale
            return C
        if self._c32 is None:
            self._c32 = np.empty((n, n), dtype=np.float32)
        C32 = self._c32
        np.copyto(C32, C)  # the factor, rounded (the same layout: its lower triangle is C's upper one)
        inv, info = lapack.spotri(C32.T, lower=1, overwrite_c=1)
        if info == 0 and not np.shares_memory(inv, C32):  # f2py copied after all: take its result
            np.copyto(C32.T, inv)
        if info != 0:  # cannot happen for a successful potrf; fall back to float64 all the same
            lapack.dpotri(c, lower=1, overwrite_c=1)
            _mirror_upper(C)
            C *= scale
            return C
        _mirror_upper(C32)
        np.multiply(C32, scale, out=C, dtype=np.float64)
        return C

    def __call__(self, theta: torch.Tensor) -> float:
        """Loss at theta for torch's L-BFGS; sets ``theta.grad``."""
        loss, g = self.evaluate(theta.detach().numpy())
        assert g is not None
        theta.grad = torch.from_numpy(g)
        return loss


def _sq_dist(Z: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None:
    """Squared Euclidean distances between the rows of Z into ``out``, by the Gram expansion."""
    sq = np.einsum("ij,ij->i", Z, Z)
    np.matmul(Z, Z.T, out=out)
    out *= -2.0
    out += sq[:, None]
    out += sq[None, :]
    np.maximum(out, 0.0, out=out)


def _zero_upper(A: npt.NDArray[np.float64]) -> None:
    """Zero the strict upper triangle of the square C-ordered A, in place, block by block."""
    n = A.shape[0]
    for i0 in range(0, n, _BLOCK):
        i1 = min(i0 + _BLOCK, n)
        A[i0:i1, i1:] = 0.0
        blk = A[i0:i1, i0:i1]
        blk[...] = np.tril(blk)


def _mirror_upper(A: npt.NDArray[np.float64] | npt.NDArray[np.float32]) -> None:
    """Copy the upper triangle of the square C-ordered A onto its lower one, in place, block by block."""
    n = A.shape[0]
    for i0 in range(0, n, _BLOCK):
        i1 = min(i0 + _BLOCK, n)
        A[i0:i1, :i0] = A[:i0, i0:i1].T
        blk = A[i0:i1, i0:i1]
        blk[...] = np.triu(blk) + np.triu(blk, 1).T


_MEMORY_KEYS = ("old_dirs", "old_stps", "ro", "H_diag")
_Memory = dict[str, object] | npt.NDArray[np.float64]  # torch L-BFGS state, or a dense inverse Hessian


def _run(objective: _Objective, theta0: npt.NDArray[np.float64], *, max_iter: int, tolerance_grad: float,
         tolerance_change: float, memory: dict[str, object] | None) -> tuple[int, bool, dict[str, object]]:
    """One L-BFGS (strong Wolfe) run from theta0; returns (iterations, out_of_time, curvature memory).

    ``memory`` (from a run on a smaller subset) seeds the inverse-Hessian approximation: the loss is per
    sample, so its curvature barely changes with the subset size, and the first step is then a quasi-Newton step
    instead of a short steepest-descent probe. At n = 3,000 (RBF, 19 features) this cut the full-size
    evaluations from 14 to 11 (512-sample pilot, before the halving stages). It uses ``torch.optim.LBFGS``'s
    state keys (stable since torch 1.x); zero ``d`` makes the first memory update a no-op, so the seeded pairs
    are used unchanged.
    """
    theta = torch.tensor(theta0, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([theta], lr=1.0, max_iter=max_iter, max_eval=int(max_iter * 1.5) + 5,
                            tolerance_grad=tolerance_grad, tolerance_change=tolerance_change,
                            history_size=20, line_search_fn="strong_wolfe")
    if memory is not None:
        opt.state[theta].update({key: memory[key] for key in _MEMORY_KEYS})
        opt.state[theta].update({"n_iter": 1, "d": torch.zeros_like(theta), "t": 1.0,
                                 "prev_flat_grad": torch.zeros_like(theta), "prev_loss": math.inf})

    def closure() -> float:
        return objective(theta)

    out_of_time = False
    try:
        opt.step(closure)  # type: ignore[no-untyped-call]
    except _StalledError:
        pass
    except _StopError:
        out_of_time = True
    state = opt.state[theta]
    iters = int(state.get("n_iter", 0)) - (1 if memory is not None else 0)
    carried = {key: state[key] for key in _MEMORY_KEYS} if "old_dirs" in state else None
    if carried is not None and not _finite_memory(carried):
        carried = None  # a blown-up curvature pair would make the next stage's first step wild
    return iters, out_of_time, carried or memory or {}


def _dense_inverse_hessian(memory: dict[str, object] | None, size: int) -> npt.NDArray[np.float64] | None:
    """The BFGS inverse Hessian that an L-BFGS curvature memory (torch's state keys) stands for, as a matrix."""
    if not memory or not memory.get("old_dirs"):
        return None
    dirs, steps, ro = memory["old_dirs"], memory["old_stps"], memory["ro"]
    assert isinstance(dirs, list) and isinstance(steps, list) and isinstance(ro, list)
    h_diag = memory["H_diag"]
    assert isinstance(h_diag, torch.Tensor | float | int)
    H: npt.NDArray[np.float64] = np.eye(size) * float(h_diag)
    for y_t, s_t, r_t in zip(dirs, steps, ro, strict=True):
        y, s_v, r = y_t.numpy(), s_t.numpy(), float(r_t)
        Hy = H @ y
        H += (r * r * float(y @ Hy) + r) * np.outer(s_v, s_v) - r * (np.outer(s_v, Hy) + np.outer(Hy, s_v))
    return H


def _polish(objective: _Objective, theta0: npt.NDArray[np.float64], H: npt.NDArray[np.float64], *,
            max_evals: int, tol_nats: float) -> tuple[int, bool, npt.NDArray[np.float64]]:
    """Quasi-Newton steps on the full-size objective from theta0, starting from the inverse Hessian H.

    H comes from the previous (half-size) stage: the loss is per sample, so its curvature carries over. Each
    step is x - H g with a BFGS update of H; it stops when the predicted gain ``g^T H g / 2`` (in nats, total)
    is under ``tol_nats``, or after ``max_evals`` evaluations, the last of which needs no gradient (a Cholesky,
    a third of an evaluation with one). A step that raises the loss is cut back by quadratic interpolation.
    Returns (evaluations, stopped by a budget, the updated H).
    """
    n, lower, upper = objective.n, objective.lower, objective.upper
    x = np.asarray(theta0, dtype=np.float64).copy()
    if lower is not None and upper is not None:
        x = np.clip(x, lower, upper)
    try:
        f, g = objective.evaluate(x)
        evals, trusted = 1, False
        while evals < max_evals and g is not None:
            # Parameters on a face of the box with the gradient pointing out stay there (projected steps, as in
            # L-BFGS-B): unprojected, flat directions (irrelevant ARD lengthscales) overshot the box on every step.
            fixed = np.zeros(x.size, dtype=bool)
            if lower is not None and upper is not None:
                fixed = ((x <= lower) & (g > 0)) | ((x >= upper) & (g < 0))
            g_free = np.where(fixed, 0.0, g)
            step = -H @ g_free
            step[fixed] = 0.0
            slope = float(g_free @ step)
            if not slope < 0.0:  # H lost positive definiteness: steepest descent, scaled like H
                step = -g_free * (float(np.trace(H)) / H.shape[0])
                slope = float(g_free @ step)
            gain = -0.5 * slope * n
            if gain < tol_nats:
                break
            # One more step should do when the quadratic model predicted the last step well: take it without a
            # gradient, and stop there.
            near = gain < _NEAR_NATS and trusted
            t = 1.0
            while True:
                last = near or evals + 1 >= max_evals
                x_new = x + t * step if lower is None or upper is None else np.clip(x + t * step, lower, upper)
                f_new, g_new = objective.evaluate(x_new, grad=not last)
                evals += 1
                if f_new <= f + 1e-4 * t * slope or evals >= max_evals or t < 1e-3:
                    break
                curv = f_new - f - t * slope  # quadratic interpolation along the step
                t = min(max(-slope * t * t / (2.0 * curv), 0.1 * t), 0.5 * t) if curv > 0 else 0.25 * t
            if f_new > f or g_new is None or near:
                break
            s_v, y_v = x_new - x, g_new - g
            sy = float(s_v @ y_v)
            if sy > 1e-12 * float(np.sqrt((s_v @ s_v) * (y_v @ y_v))):  # BFGS update, curvature condition holds
                r = 1.0 / sy
                Hy = H @ y_v
                H = H + (r * r * float(y_v @ Hy) + r) * np.outer(s_v, s_v) - r * (np.outer(s_v, Hy)
                                                                                + np.outer(Hy, s_v))
            trusted = t == 1.0 and 0.7 < (f - f_new) * n / gain < 1.4  # a full step, the gain as predicted
            x, f, g = x_new, f_new, g_new
    except _StopError:
        return objective.evals, True, H
    return evals, False, H


def _finite_memory(memory: dict[str, object]) -> bool:
    """Whether every tensor (or number) in an L-BFGS curvature memory is finite."""
    for value in memory.values():
        items = value if isinstance(value, list) else [value]
        for item in items:
            if isinstance(item, torch.Tensor):
                if not bool(torch.isfinite(item).all()):
                    return False
            elif isinstance(item, float | int) and not math.isfinite(item):
                return False
    return True


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_hyperparameters` found: theta (in the box), the profiled signal variance there, the
    final stage's factor at that point (None if the final stage never ran) and one report per stage."""

    theta: npt.NDArray[np.float64]
    signal_var: float
    factor: Factor | None
    reports: list[StageReport]


def fit_hyperparameters(
    X: npt.NDArray[np.float64], Y: npt.NDArray[np.float64], w: npt.NDArray[np.float64],
    starts: Sequence[npt.NDArray[np.float64]], *, stages: Sequence[npt.NDArray[np.intp]], kernel: str,
    ard: bool, jitter: float, max_iter: int, deadline: float | None,
    s2_bounds: tuple[float, float] = (0.0, math.inf), budget: Budget | None = None,
    on_stage: Callable[[StageReport], None] | None = None, carry_memory: bool = True,
    final_tol_nats: float = 3e-3, keep: int = 1,
    bounds: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None,
    polish: bool = True, polish_tol_nats: float = 1e-3, iso_first: bool = True, stage_tol_nats: float = 1e-3,
) -> FitResult:
    """Maximise the marginal likelihood over theta = [log lengthscale(s), log noise ratio].

    Every start runs on the first (smallest) stage; the ``keep`` best distinct optima are refined on each
    following stage (nested index sets, the last all samples in order: its factor is returned). The default
    ``keep=1``: a second optimum refined gained next to nothing for nearly twice the work
    (``benchmarks/results/gp_engine.md``).
    A spent time budget ends the current run and skips later stages, keeping the best point seen; a spent
    evaluation ``budget`` ends the current stage (the final stage keeps ``budget.reserve``). ``bounds``
    (lower, upper), each like theta: the box the likelihood is evaluated in (see the module docstring).
    ``stage_tol_nats``: L-BFGS's stopping change (total nats) on the stages before the last (1e-3: a looser
    one saved work but lost likelihood, ``benchmarks/results/gp_engine.md``).
    """
    n_all = len(stages[-1])
    if ard and iso_first and bounds is not None and X.shape[1] * _ISO_FIRST_RATIO > len(stages[0]):
        starts = _iso_warm_start(X, Y, w, starts, stages[0], kernel=kernel, jitter=jitter, max_iter=max_iter,
                                 deadline=deadline, bounds=bounds, s2_bounds=s2_bounds, budget=budget,
                                 cost=_eval_cost(len(stages[0]), max(n_all, _BUDGET_MIN_N), 1))
    best = np.asarray(starts[0], dtype=np.float64)
    best_s2 = 1.0
    factor: Factor | None = None
    candidates: list[tuple[npt.NDArray[np.float64], _Memory | None]] = [
        (np.asarray(x, dtype=np.float64), None) for x in starts]
    reports: list[StageReport] = []
    for s, idx in enumerate(stages):
        final = s == len(stages) - 1
        cost = _eval_cost(len(idx), max(n_all, _BUDGET_MIN_N), X.shape[1])
        if not final and budget is not None and not budget.allows(cost, final=False):
            continue  # no budget left before the final stage: go straight to it
        report = StageReport(n=len(idx))
        t0 = time.perf_counter()
        used0 = 0.0 if budget is None else budget.used
        objective = _Objective(X[idx], Y[idx], w[idx], kernel=kernel, ard=ard,
                               jitter=jitter, deadline=deadline, bounds=bounds, s2_bounds=s2_bounds,
                               budget=budget, cost=cost, final=final)
        objective.keep_factor = final
        if not final and not ard:  # ARD: a stalled pilot ends early at a worse optimum
            objective.stall, objective.stall_tol = _STALL_EVALS, stage_tol_nats / len(idx)
        results: list[tuple[float, npt.NDArray[np.float64], _Memory | None]] = []
        for theta0, memory in candidates:
            objective.start_run()
            # The loss is per sample: stop when an iteration gains under final_tol_nats (full size; 1e-3 before).
            H = None
            if final and carry_memory and polish and memory is not None:
                H = memory if isinstance(memory, np.ndarray) else _dense_inverse_hessian(memory, len(theta0))
            run_memory: _Memory | None
            if H is not None:
                objective.inverse32 = True
                iters, stopped, run_memory = _polish(objective, theta0, H, max_evals=max_iter,
                                                     tol_nats=polish_tol_nats)
            else:
                iters, stopped, lbfgs_memory = _run(
                    objective, theta0, max_iter=max_iter, tolerance_grad=1e-4 if final else 1e-6,
                    tolerance_change=(final_tol_nats if final else stage_tol_nats) / len(idx),
                    memory=memory if carry_memory and isinstance(memory, dict) else None)
                run_memory = lbfgs_memory
            if objective.run_best_theta is not None:
                results.append((objective.run_best, objective.run_best_theta,
                                run_memory if isinstance(run_memory, np.ndarray) or run_memory else None))
            report.runs += 1
            report.iters += iters
            report.run_losses.append(objective.run_best)
            if stopped:
                timed_out = deadline is not None and time.perf_counter() > deadline
                report.out_of_time = timed_out
                report.out_of_budget = not timed_out
                break
        report.evals = objective.evals
        report.cost = (0.0 if budget is None else budget.used - used0)
        report.seconds = time.perf_counter() - t0
        report.best_loss = min(report.run_losses) if report.run_losses else math.inf
        reports.append(report)
        if on_stage is not None:
            on_stage(report)
        if objective.best_theta is not None:
            best, best_s2 = objective.best_theta, objective.best_s2
            report.best_theta = best.tolist()
            factor = objective.factor()
        if report.out_of_time:
            break
        candidates = _distinct_best(results, keep) or candidates[:1]
    return FitResult(best, best_s2, factor, reports)


def _iso_warm_start(X: npt.NDArray[np.float64], Y: npt.NDArray[np.float64], w: npt.NDArray[np.float64],
                    starts: Sequence[npt.NDArray[np.float64]], idx: npt.NDArray[np.intp], *, kernel: str,
                    jitter: float, max_iter: int, deadline: float | None,
                    bounds: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
                    s2_bounds: tuple[float, float], budget: Budget | None, cost: float
                    ) -> list[npt.NDArray[np.float64]]:
    """ARD starts moved to the isotropic optimum on the pilot subset (the random perturbations kept).

    Measured (Matern ARD, max_evals_full=8): 363 features, 1,500 samples, 375-sample pilot: LML -1,274 from
    the plain start, -1,161 from the isotropic optimum; but 19 features, 1,000 samples: 557.05 against 559.18
    (the plain start's basin is better), hence only for many features per pilot sample.
    """
    lower, upper = bounds
    iso_bounds = (np.array([lower[:-1].min(), lower[-1]]), np.array([upper[:-1].max(), upper[-1]]))
    objective = _Objective(X[idx], Y[idx], w[idx], kernel=kernel, ard=False, jitter=jitter, deadline=deadline,
                           bounds=iso_bounds, s2_bounds=s2_bounds, budget=budget, cost=cost, final=False)
    base = np.asarray(starts[0], dtype=np.float64)
    _run(objective, np.array([base[:-1].mean(), base[-1]]), max_iter=max_iter, tolerance_grad=1e-6,
         tolerance_change=1e-3 / len(idx), memory=None)
    if objective.best_theta is None:
        return list(starts)
    iso = np.concatenate([np.full(base.size - 1, objective.best_theta[0]), objective.best_theta[-1:]])
    return [np.clip(iso + (np.asarray(x) - base), lower, upper) for x in starts]


def _distinct_best(results: list[tuple[float, npt.NDArray[np.float64], _Memory | None]], keep: int
                   ) -> list[tuple[npt.NDArray[np.float64], _Memory | None]]:
    """The ``keep`` lowest-loss optima that differ by more than 0.1 in some log parameter."""
    chosen: list[tuple[npt.NDArray[np.float64], _Memory | None]] = []
    for _, theta, memory in sorted(results, key=lambda r: r[0]):
        if all(np.abs(theta - other).max() > 0.1 for other, _ in chosen):
            chosen.append((theta, memory))
        if len(chosen) == keep:
            break
    return chosen
