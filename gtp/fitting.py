"""Fitting one superquadric to points (METHOD.md step 2), with an analytic Jacobian."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, minimize
from threadpoolctl import ThreadpoolController

from gtp import tol
from gtp.superquadric import Superquadric

# Parameter vector layout, in the solver's normalised units:
# [e1, e2, a1, a2, a3, alpha, beta, gamma, tx, ty, tz]; rotation = base @ Rx(alpha) Ry(beta) Rz(gamma).
_N_PARAMS = 11
_TINY = 1e-12
# Threaded BLAS costs 4x on these small (n, 11) problems: fits run single-threaded.
_BLAS = ThreadpoolController()


@dataclass(frozen=True)
class FitResult:
    """Outcome of a fit: test `converged` before trusting `superquadric`.

    superquadric : the fitted solid, in the points' frame and units
    error        : mean radial distance from the points to the surface, in the points' units
    cost         : the study's objective G = sqrt(a1 a2 a3) * sum (F^e1 - 1)^2, in normalised units
    converged    : False when the solver failed or the data could not be fitted
    n_points     : how many points the fit used
    """

    superquadric: Superquadric | None
    error: float
    cost: float
    converged: bool
    n_points: int

    @property
    def volume(self) -> float:
        """The fitted solid's volume; infinite for a failed fit, so it never wins a comparison."""
        return self.superquadric.volume if self.converged and self.superquadric is not None else float("inf")

    @classmethod
    def failed(cls, n_points: int) -> FitResult:
        return cls(None, float("inf"), float("inf"), False, n_points)


def _axis_rotations(angles: np.ndarray) -> tuple[np.ndarray, ...]:
    a, b, c = angles
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    drx = np.array([[0, 0, 0], [0, -sa, -ca], [0, ca, -sa]])
    dry = np.array([[-sb, 0, cb], [0, 0, 0], [-cb, 0, -sb]])
    drz = np.array([[-sc, -cc, 0], [cc, -sc, 0], [0, 0, 0]])
    return rx, ry, rz, drx, dry, drz


class _Objective:
    """Residuals r_i = (a1 a2 a3)^(1/4) (F_i^e1 - 1) and their Jacobian, sharing one evaluation.

    Arrays are laid out coordinate-major, (3, n) points and (11, n) Jacobian rows, so every
    per-coordinate operation runs over contiguous memory.
    """

    def __init__(self, points: np.ndarray, base: np.ndarray):
        self.points_t = np.ascontiguousarray(points.T)  # (3, n) normalised
        self.base = base  # (3, 3) initial world_from_part rotation
        self._x: np.ndarray | None = None
        self._r: np.ndarray | None = None
        self._jt: np.ndarray | None = None

    def rotation(self, x: np.ndarray) -> np.ndarray:
        rx, ry, rz, *_ = _axis_rotations(x[5:8])
        return self.base @ rx @ ry @ rz

    def _evaluate(self, x: np.ndarray) -> None:
        if self._x is not None and np.array_equal(x, self._x):
            return
        e1, e2 = float(x[0]), float(x[1])
        a1, a2, a3 = float(x[2]), float(x[3]), float(x[4])
        rx, ry, rz, drx, dry, drz = _axis_rotations(x[5:8])
        m = rx @ ry @ rz
        rot = self.base @ m
        p0 = self.base.T @ (self.points_t - x[8:11, None])  # (3, n) in the initial frame
        q = m.T @ p0  # (3, n) part-frame points
        absq = np.maximum(np.abs(q), _TINY)
        inv_q = np.copysign(1.0 / absq, q)  # sign(q) / |q|
        lx = np.log(absq[0] / a1)
        ly = np.log(absq[1] / a2)
        lz = np.log(absq[2] / a3)
        u = np.exp((2.0 / e2) * lx)
        v = np.exp((2.0 / e2) * ly)
        w = np.exp((2.0 / e1) * lz)
        big_a = np.maximum(u + v, _TINY)
        log_a = np.log(big_a)
        big_b = np.exp((e2 / e1) * log_a)
        f = np.maximum(big_b + w, _TINY)
        log_f = np.log(f)
        g = np.exp(e1 * log_f)
        s = (a1 * a2 * a3) ** 0.25
        gm1 = g - 1.0
        self._r = s * gm1

        k = 2.0 / e1
        bu = k * (big_b / big_a) * u  # (n,) common factors of dF/dq and dF/da
        bv = k * (big_b / big_a) * v
        kw = k * w
        sdg = s * e1 * g / f  # s * dG/dF
        jt = np.empty((_N_PARAMS, q.shape[1]))
        da_de2 = -(2.0 / e2**2) * (u * lx + v * ly)
        df_de2 = big_b * (log_a / e1 + (e2 / e1) * da_de2 / big_a)
        df_de1 = -(e2 / e1**2) * log_a * big_b - (2.0 / e1**2) * lz * w
        jt[0] = s * g * (log_f + e1 * df_de1 / f)
        jt[1] = sdg * df_de2
        jt[2] = -sdg * bu / a1 + gm1 * (s / (4.0 * a1))
        jt[3] = -sdg * bv / a2 + gm1 * (s / (4.0 * a2))
        jt[4] = -sdg * kw / a3 + gm1 * (s / (4.0 * a3))
        sdq = np.empty_like(q)  # (3, n) s * dG/dq
        sdq[0] = sdg * bu * inv_q[0]
        sdq[1] = sdg * bv * inv_q[1]
        sdq[2] = sdg * kw * inv_q[2]
        for row, dm in zip((5, 6, 7), (drx @ ry @ rz, rx @ dry @ rz, rx @ ry @ drz), strict=True):
            jt[row] = np.einsum("kn,kn->n", sdq, dm.T @ p0)
        jt[8:11] = -(rot @ sdq)
        self._x = x.copy()
        self._jt = jt

    def residuals(self, x: np.ndarray) -> np.ndarray:
        self._evaluate(x)
        assert self._r is not None
        return self._r

    def jacobian_t(self, x: np.ndarray) -> np.ndarray:
        """(11, n) transposed Jacobian."""
        self._evaluate(x)
        assert self._jt is not None
        return self._jt

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """(n, 11) Jacobian."""
        return self.jacobian_t(x).T


def _principal_frames(centred: np.ndarray) -> tuple[list[np.ndarray], bool]:
    """Candidate initial rotations (z first as the study chooses) and whether the choice was ambiguous."""
    cov = centred.T @ centred / len(centred)
    evals, evecs = np.linalg.eigh(cov)  # ascending: l1 < l2 < l3
    # Orient each axis by the sign of the third moment along it, so that moving the points rigidly
    # moves the initial frame with them (eigenvector signs are otherwise arbitrary).
    skew = np.einsum("ni,ni->i", (centred @ evecs) ** 2, centred @ evecs)
    evecs = evecs * np.where(skew < 0, -1.0, 1.0)
    gap_low, gap_high = evals[1] - evals[0], evals[2] - evals[1]
    # Elongated sets (|l1 - l2| < |l2 - l3|) take z along the long axis, flat ones along the short.
    z_first = 2 if gap_low < gap_high else 0
    ambiguous = min(gap_low, gap_high) > 0.5 * max(gap_low, gap_high, _TINY)
    frames = []
    for z_axis in (z_first, 1, 2 - z_first):
        others = [i for i in range(3) if i != z_axis]
        x_axis, y_axis = evecs[:, others[1]], evecs[:, others[0]]
        z = np.cross(x_axis, y_axis)
        frames.append(np.column_stack((x_axis, y_axis, z)))
    return frames, ambiguous


def _solve(points: np.ndarray, base: np.ndarray, solver: str) -> tuple[np.ndarray, float, bool, _Objective]:
    local = points @ base
    half = 0.5 * (local.max(axis=0) - local.min(axis=0))
    half = np.maximum(half, 1e-3 * max(half.max(), _TINY))
    x0 = np.concatenate(([1.0, 1.0], half, np.zeros(3), np.zeros(3)))
    lower = np.concatenate(([tol.EPS_MIN] * 2, half * (1 - tol.SCALE_FREEDOM), [-np.pi] * 3, [-np.inf] * 3))
    upper = np.concatenate(([tol.EPS_MAX] * 2, half * (1 + tol.SCALE_FREEDOM), [np.pi] * 3, [np.inf] * 3))
    objective = _Objective(points, base)
    if solver == "lm":
        x, ok = _projected_levenberg_marquardt(objective, x0, lower, upper)
    elif solver == "least_squares":
        result = least_squares(
            objective.residuals,
            x0,
            jac=objective.jacobian,
            bounds=(lower, upper),
            method="trf",
            x_scale="jac",
            max_nfev=200,
            ftol=1e-8,
            xtol=1e-8,
            gtol=1e-8,
        )
        x, ok = result.x, bool(result.status > 0)
    elif solver == "lbfgsb":

        def value_and_grad(x: np.ndarray) -> tuple[float, np.ndarray]:
            r = objective.residuals(x)
            return float(r @ r), 2.0 * objective.jacobian(x).T @ r

        finite_lower = [None if np.isinf(v) else float(v) for v in lower]
        finite_upper = [None if np.isinf(v) else float(v) for v in upper]
        result = minimize(
            value_and_grad,
            x0,
            jac=True,
            method="L-BFGS-B",
            bounds=list(zip(finite_lower, finite_upper, strict=True)),
            options={"maxiter": 500},
        )
        x, ok = result.x, bool(result.success)
    else:
        raise ValueError(f"solver must be 'lm', 'least_squares' or 'lbfgsb', got {solver!r}")
    r = objective.residuals(x)
    return x, float(r @ r), ok, objective


def _projected_levenberg_marquardt(
    objective: _Objective, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, max_iter: int = 60
) -> tuple[np.ndarray, bool]:
    """Levenberg-Marquardt with Marquardt's diagonal scaling and bounds (projected, active set).

    On these 11-parameter problems it reaches the optimum of scipy's trust-region reflective solver in
    the same number of steps at a fraction of the per-step overhead (bench/bench_fitting.py).
    """
    x = np.clip(x0, lower, upper)
    r = objective.residuals(x)
    cost = float(r @ r)
    damping = 1e-3
    span = upper - lower
    margin = 1e-9 * np.where(np.isfinite(span), span, 1.0)
    for _ in range(max_iter):
        jac_t = objective.jacobian_t(x)
        grad = jac_t @ r
        hess = jac_t @ jac_t.T
        scale = np.maximum(np.diag(hess), 1e-12)
        # Parameters held at a bound by the gradient stay there this step (projected Newton).
        blocked = ((x <= lower + margin) & (grad > 0)) | ((x >= upper - margin) & (grad < 0))
        free = ~blocked
        improved = False
        while damping < 1e7:
            step = np.zeros_like(x)
            try:
                step[free] = np.linalg.solve(
                    hess[np.ix_(free, free)] + damping * np.diag(scale[free]), -grad[free]
                )
            except np.linalg.LinAlgError:
                damping *= 10.0
                continue
            candidate = np.clip(x + step, lower, upper)
            r_new = objective.residuals(candidate)
            cost_new = float(r_new @ r_new)
            if cost_new < cost:
                improved = True
                break
            damping *= 10.0
        if not improved:
            return x, True
        moved = np.abs(candidate - x).max()
        decrease = cost - cost_new
        x, r, cost = candidate, r_new, cost_new
        damping = max(damping / 10.0, 1e-9)
        if decrease <= 1e-6 * max(cost, 1e-30) or moved <= 1e-7:
            return x, True
    return x, False


def radial_errors(sq: Superquadric, points: np.ndarray) -> np.ndarray:
    """(n,) float approximate distance of each point to the surface along the ray from the centre."""
    local = sq.to_part(points)
    f = np.maximum(sq.inside_outside(points), _TINY)
    return np.linalg.norm(local, axis=1) * np.abs(1.0 - f ** (-sq.shape[0] / 2.0))


def fit_superquadric(points: np.ndarray, *, solver: str = "lm", retry_poor: bool = True) -> FitResult:
    """FitResult of the study's objective on (n, 3) points; a fit that fails is returned, not raised.

    The points are centred on their centroid and scaled to unit size before the solver sees them.
    When the inertia axes leave the choice of the z axis ambiguous, or the first fit is poor, the other
    axis choices are tried and the lowest objective is kept. retry_poor=False tries them only when the
    choice is ambiguous (for callers that fit many sets that are not superquadrics at all).
    """
    points = np.asanyarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    with _BLAS.limit(limits=1, user_api="blas"):
        return _fit(points, solver, retry_poor)


def _fit(points: np.ndarray, solver: str, retry_poor: bool) -> FitResult:
    n = len(points)
    if n < _N_PARAMS or not np.all(np.isfinite(points)):
        return FitResult.failed(n)
    centroid = points.mean(axis=0)
    centred = points - centroid
    size = float(np.linalg.norm(centred, axis=1).max())  # rotation-invariant, so fits move with the points
    if size <= _TINY:
        return FitResult.failed(n)
    unit = centred / size
    frames, ambiguous = _principal_frames(unit)

    best: tuple[float, Superquadric, bool] | None = None
    for index, base in enumerate(frames):
        if index > 0 and best is not None and not ambiguous:
            if not retry_poor or float(radial_errors(best[1], points).mean()) <= tol.FIT_RETRY_ERROR * size:
                break
        x, cost, ok, objective = _solve(unit, base, solver)
        sq = Superquadric(x[0:2], x[2:5] * size, objective.rotation(x), x[8:11] * size + centroid)
        if best is None or cost < best[0]:
            best = (cost, sq, ok)
    assert best is not None
    cost, sq, ok = best
    error = float(radial_errors(sq, points).mean())
    return FitResult(sq, error, cost, ok and np.isfinite(error), n)
