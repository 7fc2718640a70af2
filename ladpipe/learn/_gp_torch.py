"""The marginal-likelihood fit behind :class:`ladpipe.learn.gp.GaussianProcess`: float64 on the CPU.

Private to ``gp.py``, which imports this module inside ``fit`` so that importing ``ladpipe.learn.gp`` (and the
wheelchair runtime) never imports torch. torch provides the optimiser (``torch.optim.LBFGS``, strong Wolfe) and
autograd through the log parametrisation; the n x n work is LAPACK (potrf, potrs, potri) on preallocated numpy
buffers, in place.

Why not torch.linalg for the n x n part (measured here, n = 3,000, one thread): ``cholesky_ex`` +
``cholesky_solve`` + ``cholesky_inverse`` made 12 n x n layout copies per evaluation (row- to column-major and
back, a ``tril``), 0.7 s of the 2.3 s CPU an evaluation cost; autograd through the kernel elementwise ops allocated
fresh 72 MB temporaries (page faults) and cost another 0.5 to 1 s. In-place LAPACK on Fortran views of the
buffers copies nothing.

One evaluation = one Cholesky + one inverse from it (about n^3 flops) + O(n^2 d) for the kernel. The gradient
with respect to the covariance, ``G = d loss / d Ky = (k Ky^-1 - alpha alpha^T) / (2 n)``, is formed in closed
form; with ``M = G * dK/dD`` (elementwise, D the squared scaled distances) every hyper-parameter gradient is a
trace against G or M. For ARD, D comes from Z = X / l and ``d loss / d Z = 4 (diag(M 1) Z - M Z)``: O(n^2 d) flops,
O(n d) memory, never an n x n x d tensor.

Bounded log parameters. Unbounded, L-BFGS on Matern ARD at 67 features (the sweep's SubSamp64 cell) let
irrelevant lengthscales drift to e^18 while the curvature along them flattened; one quasi-Newton step then put
log lengthscales at -153 and +451, the gradient there was 1e119, that pair entered the curvature memory carried
to the next stage, and the full-size run evaluated only NaN points while its line search extrapolated until a
float overflowed (``OverflowError: (34, 'Numerical result out of range')``). Now every evaluation is made at
theta projected onto a box (``bounds``, from gp.py: wide, relative to the data) and, outside it, adds a smooth
quadratic exterior penalty ``_PENALTY * |theta - proj(theta)|^2``: inside the box the objective is exactly the
marginal likelihood (no prior), outside it rises, so steps past the box come back. Non-finite results and
Cholesky failures are a finite wall, and non-finite curvature memory is never carried.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import torch
from scipy.linalg import blas, lapack

__all__ = ["Factor", "StageReport", "fit_hyperparameters"]

_LOG_2PI = math.log(2.0 * math.pi)
_JITTER_TRIES = 8  # jitter, 10 x jitter, ... before a point is declared infeasible
_BLOCK = 128  # rows per block when mirroring a triangle (small: the diagonal blocks go through triu temporaries)
_PENALTY = 1.0  # exterior penalty per squared log unit outside the box (the loss is per sample: O(1))
_WALL = 1e10  # loss returned (zero gradient) where Ky cannot be factored or a value is not finite


class _OutOfTimeError(Exception):
    """Raised inside the L-BFGS closure once the time budget is spent."""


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


class _Objective:
    """Negative log marginal likelihood per sample, with its gradient, on one training subset."""

    def __init__(self, X: npt.NDArray[np.float64], Y: npt.NDArray[np.float64], w: npt.NDArray[np.float64], *,
                 kernel: str, ard: bool, noise_floor: float, jitter: float, deadline: float | None,
                 bounds: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None) -> None:
        self.X = np.ascontiguousarray(X)
        self.lower = None if bounds is None else torch.from_numpy(np.asarray(bounds[0], dtype=np.float64))
        self.upper = None if bounds is None else torch.from_numpy(np.asarray(bounds[1], dtype=np.float64))
        self.X_t = torch.from_numpy(self.X)
        self.Y = np.asfortranarray(Y)
        self.w = w
        self.kernel = kernel
        self.noise_floor = noise_floor
        self.jitter = jitter
        self.deadline = deadline
        self.n, self.k = Y.shape
        n = self.n
        self.D = np.empty((n, n))  # D; for matern32 then 1 + sqrt(3 D)
        self.K = np.empty((n, n))  # K, then M
        self.C = np.empty((n, n))  # Ky, its Cholesky factor (Fortran view), Ky^-1, then G
        self.D0: npt.NDArray[np.float64] | None = None
        if not ard:  # isotropic: unscaled distances once, then only rescaled
            self.D0 = np.empty((n, n))
            _sq_dist(self.X, out=self.D0)
        self.evals = 0
        self.run_best = math.inf  # best loss of the current run, at run_best_theta
        self.run_best_theta: torch.Tensor | None = None
        self.best_loss = math.inf  # best loss of all runs on this subset, at best_theta
        self.best_theta: torch.Tensor | None = None
        self.keep_factor = False  # keep the factor at the best point (final stage: reused by gp.py)
        self.best_factor: Factor | None = None

    def _kernel(self, s2: float, inv_l2: float, Z: npt.NDArray[np.float64] | None) -> None:
        """K (noise-free) into self.K; self.D keeps D (rbf) or 1 + r, r = sqrt(3 D) (matern32)."""
        D, K = self.D, self.K
        if self.D0 is not None:
            np.multiply(self.D0, inv_l2, out=D)
        else:
            assert Z is not None
            _sq_dist(Z, out=D)
        if self.kernel == "rbf":
            np.multiply(D, -0.5, out=K)
            np.exp(K, out=K)
        else:
            D *= 3.0
            np.sqrt(D, out=D)
            np.negative(D, out=K)
            np.exp(K, out=K)
            D += 1.0
            K *= D  # (1 + r) exp(-r)
        K *= s2

    def _factor(self, noise_i: npt.NDArray[np.float64], s2: float) -> tuple[npt.NDArray[np.float64], float] | None:
        """Cholesky of Ky = K + diag(noise_i) (+ jitter) in self.C; returns (Fortran view of L, jitter) or None."""
        C, n = self.C, self.n
        step = self.jitter * s2
        added = 0.0
        for _ in range(_JITTER_TRIES + 1):
            np.copyto(C, self.K)
            C.reshape(-1)[:: n + 1] += noise_i + added
            c, info = lapack.dpotrf(C.T, lower=1, overwrite_a=1, clean=0)
            if info == 0:
                return c, added
            added, step = step, step * 10.0
        return None

    def __call__(self, theta: torch.Tensor) -> float:
        """Loss at theta; sets ``theta.grad``. Raises :class:`_OutOfTimeError` past the deadline."""
        if self.deadline is not None and self.evals > 0 and time.perf_counter() > self.deadline:
            raise _OutOfTimeError
        self.evals += 1
        theta.grad = None
        penalty_t: torch.Tensor | None = None
        inner = theta
        if self.lower is not None and self.upper is not None:
            inner = torch.clamp(theta, self.lower, self.upper)  # the gradient passes inside the box only
            if bool((inner != theta).any()):
                penalty_t = _PENALTY * ((theta - inner.detach()) ** 2).sum()
        s2_t = torch.exp(inner[0])
        noise_t = self.noise_floor + torch.exp(inner[-1])
        scale_t = torch.exp(-inner[1:-1])  # 1 / l
        Z_t = self.X_t * scale_t if self.D0 is None else None
        s2, noise = float(s2_t.detach()), float(noise_t.detach())
        Z = None if Z_t is None else Z_t.detach().numpy()
        inv_l = float(scale_t[0].detach())
        self._kernel(s2, inv_l * inv_l, Z)
        noise_i = noise / self.w
        factored = self._factor(noise_i, s2) if np.isfinite(self.K).all() else None
        if factored is None:  # infeasible even with jitter: a finite wall (inf makes the line search's t NaN)
            return self._wall(theta)
        c, added = factored
        alpha, _ = lapack.dpotrs(c, self.Y, lower=1)
        lml = (-0.5 * float((self.Y * alpha).sum()) - self.k * float(np.log(np.diagonal(c)).sum())
               - 0.5 * self.n * self.k * _LOG_2PI)
        loss = float(-lml / self.n)
        if not math.isfinite(loss):
            return self._wall(theta)
        factor = (Factor(np.ascontiguousarray(np.tril(c)), np.ascontiguousarray(alpha), added, lml)
                  if loss < self.best_loss and self.keep_factor else None)
        lapack.dpotri(c, lower=1, overwrite_c=1)  # Ky^-1: lower of the Fortran view = upper of C
        G = self.C
        _mirror_upper(G)
        G *= 0.5 * self.k / self.n
        for j in range(self.k):  # G -= alpha alpha^T / (2 n), in place (G symmetric: its transpose is G)
            blas.dger(-0.5 / self.n, alpha[:, j], alpha[:, j], a=G.T, overwrite_a=1)
        g_s2 = float(np.vdot(G, self.K)) / s2
        g_noise = float((np.diagonal(G) / self.w).sum())
        M = self.K
        M *= G  # M = G * dK/dD
        if self.kernel == "rbf":
            M *= -0.5
        else:
            M /= self.D
            M *= -1.5
        outputs: list[torch.Tensor] = [s2_t, noise_t]
        grads = [torch.tensor(g_s2, dtype=torch.float64), torch.tensor(g_noise, dtype=torch.float64)]
        if self.D0 is not None:  # D = D0 / l^2 = D0 scale^2
            outputs.append(scale_t)
            grads.append(torch.tensor([2.0 * float(scale_t[0].detach()) * float(np.vdot(M, self.D0))]))
        else:
            assert Z is not None and Z_t is not None
            g_Z = (Z * M.sum(1)[:, None] - M @ Z) * 4.0
            outputs.append(Z_t)
            grads.append(torch.from_numpy(g_Z))
        if penalty_t is not None:
            outputs.append(penalty_t)
            grads.append(torch.tensor(1.0, dtype=torch.float64))
        torch.autograd.backward(outputs, grads)
        assert theta.grad is not None
        if not bool(torch.isfinite(theta.grad).all()):
            return self._wall(theta)
        # The best point is the projected one, at the marginal likelihood itself (the penalty is not part of it).
        if loss < self.run_best:
            self.run_best = loss
            self.run_best_theta = inner.detach().clone()
        if loss < self.best_loss:
            self.best_loss = loss
            self.best_theta = inner.detach().clone()
            if factor is not None:
                self.best_factor = factor
        return loss + (0.0 if penalty_t is None else float(penalty_t.detach()))

    def _wall(self, theta: torch.Tensor) -> float:
        """A point the line search must back away from: a large finite loss with zero gradient."""
        theta.grad = torch.zeros_like(theta)
        return _WALL


def _sq_dist(Z: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None:
    """Squared Euclidean distances between the rows of Z into ``out``, by the Gram expansion."""
    sq = np.einsum("ij,ij->i", Z, Z)
    np.matmul(Z, Z.T, out=out)
    out *= -2.0
    out += sq[:, None]
    out += sq[None, :]
    np.maximum(out, 0.0, out=out)


def _mirror_upper(A: npt.NDArray[np.float64]) -> None:
    """Copy the upper triangle of the square C-ordered A onto its lower one, in place, block by block."""
    n = A.shape[0]
    for i0 in range(0, n, _BLOCK):
        i1 = min(i0 + _BLOCK, n)
        A[i0:i1, :i0] = A[:i0, i0:i1].T
        blk = A[i0:i1, i0:i1]
        blk[...] = np.triu(blk) + np.triu(blk, 1).T


_MEMORY_KEYS = ("old_dirs", "old_stps", "ro", "H_diag")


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
    except _OutOfTimeError:
        out_of_time = True
    state = opt.state[theta]
    iters = int(state.get("n_iter", 0)) - (1 if memory is not None else 0)
    carried = {key: state[key] for key in _MEMORY_KEYS} if "old_dirs" in state else None
    if carried is not None and not _finite_memory(carried):
        carried = None  # a blown-up curvature pair would make the next stage's first step wild
    return iters, out_of_time, carried or memory or {}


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


def fit_hyperparameters(
    X: npt.NDArray[np.float64], Y: npt.NDArray[np.float64], w: npt.NDArray[np.float64],
    starts: Sequence[npt.NDArray[np.float64]], *, stages: Sequence[npt.NDArray[np.intp]], kernel: str,
    ard: bool, noise_floor: float, jitter: float, max_iter: int, deadline: float | None,
    on_stage: Callable[[StageReport], None] | None = None, carry_memory: bool = True,
    final_tol_nats: float = 3e-3, keep: int = 1,
    bounds: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None = None,
) -> tuple[npt.NDArray[np.float64], Factor | None, list[StageReport]]:
    """Maximise the marginal likelihood; returns the best theta, the final stage's factor there, and the reports.

    theta = [log signal variance, log lengthscale(s), log(noise - noise_floor)]. Every start runs on the first
    (smallest) stage; the ``keep`` best distinct optima are refined on each following stage (nested index sets,
    the last all samples in order: its factor is returned). ``keep=2`` was measured on Matern ARD at n = 1,000:
    +0.006 nats for 1.8x the full-size evaluations, so the default is 1. A spent time budget ends the current run
    and skips later stages, keeping the best point seen. ``bounds`` (lower, upper), each like theta: the box the
    likelihood is evaluated in (see the module docstring); the returned theta lies in it.
    """
    best = np.asarray(starts[0], dtype=np.float64)
    factor: Factor | None = None
    candidates: list[tuple[npt.NDArray[np.float64], dict[str, object] | None]] = [
        (np.asarray(x, dtype=np.float64), None) for x in starts]
    reports: list[StageReport] = []
    for s, idx in enumerate(stages):
        report = StageReport(n=len(idx))
        t0 = time.perf_counter()
        objective = _Objective(X[idx], Y[idx], w[idx], kernel=kernel, ard=ard, noise_floor=noise_floor,
                               jitter=jitter, deadline=deadline, bounds=bounds)
        final = s == len(stages) - 1
        objective.keep_factor = final
        results: list[tuple[float, npt.NDArray[np.float64], dict[str, object] | None]] = []
        for theta0, memory in candidates:
            objective.run_best, objective.run_best_theta = math.inf, None
            # The loss is per sample: stop when an iteration gains under final_tol_nats (full size; 1e-3 before).
            iters, out_of_time, run_memory = _run(objective, theta0, max_iter=max_iter,
                                                  tolerance_grad=1e-4 if final else 1e-6,
                                                  tolerance_change=(final_tol_nats if final else 1e-3) / len(idx),
                                                  memory=memory if carry_memory else None)
            if objective.run_best_theta is not None:
                results.append((objective.run_best, objective.run_best_theta.numpy().astype(np.float64),
                                run_memory or None))
            report.runs += 1
            report.iters += iters
            report.run_losses.append(objective.run_best)
            if out_of_time:
                report.out_of_time = True
                break
        report.evals = objective.evals
        report.seconds = time.perf_counter() - t0
        report.best_loss = min(report.run_losses) if report.run_losses else math.inf
        reports.append(report)
        if on_stage is not None:
            on_stage(report)
        if objective.best_theta is not None:
            best = objective.best_theta.numpy().astype(np.float64)
            factor = objective.best_factor
        if report.out_of_time:
            break
        candidates = _distinct_best(results, keep) or candidates[:1]
    return best, factor, reports


def _distinct_best(results: list[tuple[float, npt.NDArray[np.float64], dict[str, object] | None]], keep: int
                   ) -> list[tuple[npt.NDArray[np.float64], dict[str, object] | None]]:
    """The ``keep`` lowest-loss optima that differ by more than 0.1 in some log parameter."""
    chosen: list[tuple[npt.NDArray[np.float64], dict[str, object] | None]] = []
    for _, theta, memory in sorted(results, key=lambda r: r[0]):
        if all(np.abs(theta - other).max() > 0.1 for other, _ in chosen):
            chosen.append((theta, memory))
        if len(chosen) == keep:
            break
    return chosen
