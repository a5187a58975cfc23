"""Fitting one superquadric to points (METHOD.md step 2), with an analytic Jacobian."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, minimize
from threadpoolctl import ThreadpoolController

from gtp import tol
from gtp.superquadric import Superquadric

# Parameter vector layout, in the solver's normalised units:
# [e1, e2, a1, a2, a3, alpha, beta, gamma, tx, ty, tz]; rotation = base @ Rx(alpha) Ry(beta) Rz(gamma).
_N_PARAMS = 11
_TINY = tol.TINY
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


# Rotations about x, y and z by an angle t are _ROT_ONE + cos t * _ROT_COS + sin t * _ROT_SIN, each
# (3, 3, 3) indexed [axis, row, column]; every entry is 0, 1, +-cos or +-sin, so the sums are exact.
_ROT_ONE = np.zeros((3, 3, 3))
_ROT_COS = np.zeros((3, 3, 3))
_ROT_SIN = np.zeros((3, 3, 3))
for _axis, (_i, _j) in enumerate(((1, 2), (2, 0), (0, 1))):
    _ROT_ONE[_axis, _axis, _axis] = 1.0
    _ROT_COS[_axis, _i, _i] = _ROT_COS[_axis, _j, _j] = 1.0
    _ROT_SIN[_axis, _i, _j], _ROT_SIN[_axis, _j, _i] = -1.0, 1.0


def _axis_rotations(angles: np.ndarray, derivatives: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(b, 3, 3, 3) Rx, Ry, Rz of (b, 3) float angles (alpha, beta, gamma), and their derivatives."""
    cos, sin = np.cos(angles)[:, :, None, None], np.sin(angles)[:, :, None, None]
    rotations = _ROT_ONE + cos * _ROT_COS + sin * _ROT_SIN
    return rotations, (cos * _ROT_SIN - sin * _ROT_COS) if derivatives else None


def _transposed(m: np.ndarray) -> np.ndarray:
    """(..., j, i) view of (..., i, j) stacked matrices."""
    return np.swapaxes(m, -1, -2)


class _Objective:
    """Residuals r_i = (a1 a2 a3)^(1/4) (F_i^e1 - 1) and their Jacobian, for b problems at once.

    points : (b, n, 3) float normalised points, each problem padded to the longest one
    base   : (b, 3, 3) float initial world_from_part rotations
    mask   : optional (b, n) bool, False on padding: padding gets zero residuals and Jacobian rows,
             so it adds nothing to any sum
    Arrays are laid out coordinate-major, (k, 3, n) points and (k, 11, n) Jacobian rows, so every
    per-coordinate operation runs over contiguous memory. A fit of a few hundred points costs numpy
    call overhead, not arithmetic; sharing each call among the problems of a batch is the speed-up.
    """

    def __init__(self, points: np.ndarray, base: np.ndarray, mask: np.ndarray | None = None):
        self.points_t = np.ascontiguousarray(_transposed(points))  # (b, 3, n)
        self.base = base
        self.weights = None if mask is None or mask.all() else mask.astype(np.float64)

    def rotation(self, x: np.ndarray) -> np.ndarray:
        """(b, 3, 3) world_from_part rotations of (b, 11) parameters."""
        rotations, _ = _axis_rotations(x[:, 5:8], derivatives=False)
        return self.base @ rotations[:, 0] @ rotations[:, 1] @ rotations[:, 2]

    def evaluate(self, x: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(k, n) residuals and (k, 11, n) transposed Jacobian of problems rows at (k, 11) x."""
        r, jac_t = self._evaluate(x, rows, jacobian=True)
        assert jac_t is not None
        return r, jac_t

    def _evaluate(
        self, x: np.ndarray, rows: np.ndarray, jacobian: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """(k, n) residuals and (k, 11, n) transposed Jacobian (None if not asked) of problems rows at x.

        x : (k, 11) float parameters; rows : (k,) int problem indices
        """
        whole = len(rows) == len(self.base)  # rows are sorted: all of them means no gather
        base = self.base if whole else self.base[rows]
        points_t = self.points_t if whole else self.points_t[rows]
        e1, e2, scales = x[:, 0:1], x[:, 1:2], x[:, 2:5]  # (k, 1) broadcast over the points
        rotations, drot = _axis_rotations(x[:, 5:8], jacobian)
        rx, ry, rz = rotations[:, 0], rotations[:, 1], rotations[:, 2]
        rxy = rx @ ry
        m = rxy @ rz
        p0 = _transposed(base) @ (points_t - x[:, 8:11, None])  # (k, 3, n) initial frame
        q = _transposed(m) @ p0  # (k, 3, n) part-frame points
        absq = np.maximum(np.abs(q), _TINY)
        logs = np.log(absq / scales[:, :, None])  # (k, 3, n) log(|x| / a1), log(|y| / a2), log(|z| / a3)
        powers = np.exp((2.0 / x[:, [1, 1, 0], None]) * logs)  # (k, 3, n) u, v, w: (|x|/a1)^(2/e2), ...
        u, v, w = powers[:, 0], powers[:, 1], powers[:, 2]
        big_a = np.maximum(u + v, _TINY)
        log_a = np.log(big_a)
        big_b = np.exp((e2 / e1) * log_a)
        f = np.maximum(big_b + w, _TINY)
        log_f = np.log(f)
        g = np.exp(e1 * log_f)
        s = np.prod(scales, axis=1, keepdims=True) ** 0.25  # (k, 1)
        gm1 = g - 1.0
        r = s * gm1
        weights = None if self.weights is None else self.weights if whole else self.weights[rows]
        if weights is not None:
            r *= weights
        if not jacobian:
            return r, None

        k = 2.0 / e1
        # (k, 3, n) common factors of dF/dq and dF/da: 2/e1 B/A u, 2/e1 B/A v, 2/e1 w
        factors = powers * (k * (big_b / big_a))[:, None]
        factors[:, 2] = k * w
        sdg = s * e1 * g / f  # s * dG/dF
        lx, ly, lz = logs[:, 0], logs[:, 1], logs[:, 2]
        da_de2 = -(2.0 / e2**2) * (u * lx + v * ly)
        df_de2 = big_b * (log_a / e1 + (e2 / e1) * da_de2 / big_a)
        df_de1 = -(e2 / e1**2) * log_a * big_b - (2.0 / e1**2) * lz * w
        jt = np.empty((len(rows), _N_PARAMS, q.shape[2]))
        jt[:, 0] = s * g * (log_f + e1 * df_de1 / f)
        jt[:, 1] = sdg * df_de2
        jt[:, 2:5] = (
            -sdg[:, None] * factors / scales[:, :, None] + gm1[:, None] * (s / (4.0 * scales))[:, :, None]
        )
        # (k, 3, n) s * dG/dq, sign(q) / |q| standing in for d|q|/dq / |q|
        sdq = sdg[:, None] * factors * np.copysign(1.0 / absq, q)
        assert drot is not None
        dms = np.empty((len(rows), 3, 3, 3))  # d(rx ry rz)/d(alpha, beta, gamma)
        dms[:, 0], dms[:, 1], dms[:, 2] = drot[:, 0] @ ry @ rz, rx @ drot[:, 1] @ rz, rxy @ drot[:, 2]
        # (k, 3, 3, n) dm^T p0 of each angle, as one (9, 3) @ (3, n) product per problem
        moved = (_transposed(dms).reshape(-1, 9, 3) @ p0).reshape(-1, 3, 3, q.shape[2])
        jt[:, 5:8] = (sdq[:, None] * moved).sum(axis=2)
        jt[:, 8:11] = -((base @ m) @ sdq)
        if weights is not None:
            jt *= weights[:, None, :]
        return r, jt

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """(n,) residuals of a single problem at (11,) x (for scipy's solvers)."""
        return self._evaluate(x[None], np.zeros(1, dtype=np.int64), jacobian=False)[0][0]

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """(n, 11) Jacobian of a single problem at (11,) x (for scipy's solvers)."""
        return self.evaluate(x[None], np.zeros(1, dtype=np.int64))[1][0].T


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


def _start(unit: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(11,) initial parameters and their lower and upper bounds for unit points in frame base."""
    local = unit @ base
    half = 0.5 * (local.max(axis=0) - local.min(axis=0))
    half = np.maximum(half, tol.MIN_HALF_EXTENT * max(half.max(), _TINY))
    x0 = np.concatenate(([1.0, 1.0], half, np.zeros(3), np.zeros(3)))
    lower = np.concatenate(([tol.EPS_MIN] * 2, half * (1 - tol.SCALE_FREEDOM), [-np.pi] * 3, [-np.inf] * 3))
    upper = np.concatenate(([tol.EPS_MAX] * 2, half * (1 + tol.SCALE_FREEDOM), [np.pi] * 3, [np.inf] * 3))
    return x0, lower, upper


# One solved problem: (11,) parameters, objective value, converged, (3, 3) world_from_part rotation.
_Solved = tuple[np.ndarray, float, bool, np.ndarray]


def _solve_lm(problems: list[tuple[np.ndarray, np.ndarray]]) -> list[_Solved]:
    """Each (n_i, 3) unit point set in its (3, 3) initial frame, solved by one batched LM run."""
    longest = max(len(unit) for unit, _ in problems)
    points = np.empty((len(problems), longest, 3))
    mask = np.zeros((len(problems), longest), dtype=bool)
    for i, (unit, _) in enumerate(problems):
        # Padding repeats the first point (any finite point will do: its residual is masked out).
        points[i, : len(unit)], points[i, len(unit) :] = unit, unit[0]
        mask[i, : len(unit)] = True
    x0, lower, upper = (np.array(v) for v in zip(*(_start(u, b) for u, b in problems), strict=True))
    objective = _Objective(points, np.array([base for _, base in problems]), mask)
    x, cost, ok = _projected_levenberg_marquardt(objective, x0, lower, upper)
    rotations = objective.rotation(x)
    return [(x[i], float(cost[i]), bool(ok[i]), rotations[i]) for i in range(len(problems))]


def _solve_scipy(unit: np.ndarray, base: np.ndarray, solver: str) -> _Solved:
    """One unit point set in its initial frame, solved by scipy's least_squares or L-BFGS-B."""
    x0, lower, upper = _start(unit, base)
    objective = _Objective(unit[None], base[None])
    if solver == "least_squares":
        result = least_squares(
            objective.residuals,
            x0,
            jac=objective.jacobian,
            bounds=(lower, upper),
            method="trf",
            x_scale="jac",
            max_nfev=200,
            ftol=tol.SOLVER_TOL,
            xtol=tol.SOLVER_TOL,
            gtol=tol.SOLVER_TOL,
        )
        x, ok = result.x, bool(result.status > 0)
    else:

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
    r = objective.residuals(x)
    return x, float(r @ r), ok, objective.rotation(x[None])[0]


def _damped_steps(
    hess: np.ndarray, grad: np.ndarray, scale: np.ndarray, free: np.ndarray, damping: np.ndarray
) -> np.ndarray:
    """(k, 11) Marquardt steps; zero on blocked parameters, NaN where the damped system is singular.

    hess : (k, 11, 11); grad, scale : (k, 11); free : (k, 11) bool; damping : (k,)
    """
    eye = np.eye(_N_PARAMS)
    system = hess + damping[:, None, None] * (scale[:, :, None] * eye)
    # Blocked parameters get an identity row and column and a zero right-hand side: a zero step,
    # and the free parameters solve the same system as the one restricted to them.
    system = np.where(free[:, :, None] & free[:, None, :], system, eye)
    rhs = np.where(free, -grad, 0.0)[:, :, None]
    try:
        return np.linalg.solve(system, rhs)[:, :, 0]
    except np.linalg.LinAlgError:
        steps = np.full(grad.shape, np.nan)
        for i in range(len(grad)):
            try:
                steps[i] = np.linalg.solve(system[i], rhs[i])[:, 0]
            except np.linalg.LinAlgError:
                pass  # NaN: the candidate is rejected and the damping grows, as for any failed step
        return steps


def _linearised(
    x: np.ndarray, r: np.ndarray, jac_t: np.ndarray, lower: np.ndarray, upper: np.ndarray, margin: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(k, 11) gradient, (k, 11, 11) Gauss-Newton Hessian, (k, 11) Marquardt scale, (k, 11) bool free.

    x : (k, 11); r : (k, n); jac_t : (k, 11, n); lower, upper, margin : (k, 11)
    """
    grad = (jac_t @ r[:, :, None])[:, :, 0]
    hess = jac_t @ _transposed(jac_t)
    scale = np.maximum(np.diagonal(hess, axis1=1, axis2=2), tol.TINY)
    # Parameters held at a bound by the gradient stay there this step (projected Newton).
    blocked = ((x <= lower + margin) & (grad > 0)) | ((x >= upper - margin) & (grad < 0))
    return grad, hess, scale, ~blocked


def _projected_levenberg_marquardt(
    objective: _Objective, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, max_iter: int = 60
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(b, 11) parameters, (b,) objective and (b,) bool converged of b problems solved side by side.

    Levenberg-Marquardt with Marquardt's diagonal scaling and bounds (projected, active set); each
    problem keeps its own damping, iteration count and stopping test, exactly as if run alone, and
    the batch only shares the numpy calls: the state holds the running problems only. On these
    11-parameter problems it reaches the optimum of scipy's trust-region reflective solver in the
    same number of steps at a fraction of the per-step overhead (bench/bench_fitting.py).
    x0, lower, upper : (b, 11) float
    """
    out_x, out_cost, out_ok = np.empty_like(x0), np.empty(len(x0)), np.ones(len(x0), dtype=bool)
    rows = np.arange(len(x0))  # the running problems
    span = upper - lower
    margin = tol.BOUND_MARGIN * np.where(np.isfinite(span), span, 1.0)
    x = np.clip(x0, lower, upper)
    # The Jacobian comes with every evaluation: an accepted step needs it next, at no extra call.
    r, jac_t = objective.evaluate(x, rows)
    cost = np.einsum("bn,bn->b", r, r)
    grad, hess, scale, free = _linearised(x, r, jac_t, lower, upper, margin)
    damping, iterations = np.full(len(x0), tol.LM_DAMPING_START), np.ones(len(x0), dtype=np.int64)
    while len(rows):
        steps = _damped_steps(hess, grad, scale, free, damping)
        candidate = np.clip(x + steps, lower, upper)
        r_new, jac_t = objective.evaluate(candidate, rows)
        cost_new = np.einsum("bn,bn->b", r_new, r_new)
        better = cost_new < cost  # NaN (a singular step) is never better
        moved = np.abs(candidate - x).max(axis=1)
        decrease = cost - cost_new
        x = np.where(better[:, None], candidate, x)
        r = np.where(better[:, None], r_new, r)
        cost = np.where(better, cost_new, cost)
        damping = np.where(better, np.maximum(damping / 10.0, tol.LM_DAMPING_MIN), damping * 10.0)
        converged = better & (
            (decrease <= tol.LM_COST_DECREASE * np.maximum(cost, tol.TINY_COST)) | (moved <= tol.LM_STEP)
        )
        stuck = ~better & (damping >= 1e7)  # no step improves: converged where it is
        spent = better & ~converged & (iterations >= max_iter)
        finished = converged | stuck | spent
        again = better & ~finished  # these start a new iteration at their new x
        if again.any():
            iterations[again] += 1
            lin = _linearised(x[again], r[again], jac_t[again], lower[again], upper[again], margin[again])
            grad[again], hess[again], scale[again], free[again] = lin
        if finished.any():
            done = rows[finished]
            out_x[done], out_cost[done], out_ok[done] = x[finished], cost[finished], ~spent[finished]
            keep = ~finished
            rows, x, r, cost, damping, iterations = (a[keep] for a in (rows, x, r, cost, damping, iterations))
            grad, hess, scale, free, lower, upper, margin = (
                a[keep] for a in (grad, hess, scale, free, lower, upper, margin)
            )
    return out_x, out_cost, out_ok


def radial_errors(sq: Superquadric, points: np.ndarray) -> np.ndarray:
    """(n,) float approximate distance of each point to the surface along the ray from the centre."""
    local = sq.to_part(points)
    f = np.maximum(sq.inside_outside(points), _TINY)
    return np.linalg.norm(local, axis=1) * np.abs(1.0 - f ** (-sq.shape[0] / 2.0))


def _checked(points: np.ndarray) -> np.ndarray:
    points = np.asanyarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    return points


def fit_superquadric(points: np.ndarray, *, solver: str = "lm", retry_poor: bool = True) -> FitResult:
    """FitResult of the study's objective on (n, 3) points; a fit that fails is returned, not raised.

    The points are centred on their centroid and scaled to unit size before the solver sees them.
    When the inertia axes leave the choice of the z axis ambiguous, or the first fit is poor, the other
    axis choices are tried and the lowest objective is kept. retry_poor=False tries them only when the
    choice is ambiguous (for callers that fit many sets that are not superquadrics at all).
    """
    if solver not in ("lm", "least_squares", "lbfgsb"):
        raise ValueError(f"solver must be 'lm', 'least_squares' or 'lbfgsb', got {solver!r}")
    with _BLAS.limit(limits=1, user_api="blas"):
        return _fit([_checked(points)], solver, retry_poor)[0]


def fit_superquadrics(point_sets: Sequence[np.ndarray], *, retry_poor: bool = True) -> list[FitResult]:
    """FitResult of each (n_i, 3) point set: fit_superquadric of each, the "lm" solver run as one batch.

    Each set is solved as if alone (its own damping, steps and stopping test), so the results are
    those of fitting the sets one by one, to rounding; the batch shares numpy's per-call overhead,
    which is most of the cost of a fit of a few hundred points.
    """
    if not len(point_sets):
        return []
    with _BLAS.limit(limits=1, user_api="blas"):
        return _fit([_checked(p) for p in point_sets], "lm", retry_poor)


@dataclass(frozen=True)
class _Prepared:
    """A point set made ready for the solver: (n, 3) unit points, centred and scaled, and its frames."""

    points: np.ndarray
    centroid: np.ndarray
    size: float
    unit: np.ndarray
    frames: list[np.ndarray]
    ambiguous: bool

    @classmethod
    def from_points(cls, points: np.ndarray) -> _Prepared | None:
        """The prepared set, or None when it cannot be fitted (too few, non-finite or coincident points)."""
        if len(points) < _N_PARAMS or not np.all(np.isfinite(points)):
            return None
        centroid = points.mean(axis=0)
        centred = points - centroid
        size = float(np.linalg.norm(centred, axis=1).max())  # rotation-invariant: fits move with points
        if size <= _TINY:
            return None
        unit = centred / size
        frames, ambiguous = _principal_frames(unit)
        return cls(points, centroid, size, unit, frames, ambiguous)

    def superquadric(self, x: np.ndarray, rotation: np.ndarray) -> Superquadric:
        """The solid of (11,) solver parameters x, back in the points' frame and units."""
        return Superquadric(x[0:2], x[2:5] * self.size, rotation, x[8:11] * self.size + self.centroid)


def _is_poor(p: _Prepared | None, best: tuple[float, Superquadric, bool] | None) -> bool:
    """Whether an unambiguous set's best fit so far is poor enough to try its next frame."""
    if p is None or p.ambiguous or best is None:
        return False
    return not float(radial_errors(best[1], p.points).mean()) <= tol.FIT_RETRY_ERROR * p.size


def _fit(point_sets: list[np.ndarray], solver: str, retry_poor: bool) -> list[FitResult]:
    """FitResult of each point set; the frames every set tries are solved together, round by round.

    A set with an ambiguous z axis tries its three frames at once; otherwise the first frame, then
    (retry_poor) the next one while the best fit so far is poor, and the lowest objective is kept,
    the earlier frame winning a tie.
    """
    prepared = [_Prepared.from_points(p) for p in point_sets]
    best: list[tuple[float, Superquadric, bool] | None] = [None] * len(prepared)
    jobs = [(i, f) for i, p in enumerate(prepared) if p is not None for f in range(3 if p.ambiguous else 1)]
    for next_frame in (1, 2, None):
        problems = [(prepared[i].unit, prepared[i].frames[f]) for i, f in jobs]  # type: ignore[union-attr]
        if solver == "lm":
            solved = _solve_lm(problems) if problems else []
        else:
            solved = [_solve_scipy(unit, base, solver) for unit, base in problems]
        for (i, _), (x, cost, ok, rotation) in zip(jobs, solved, strict=True):
            current = best[i]
            if current is None or cost < current[0]:
                best[i] = (cost, prepared[i].superquadric(x, rotation), ok)  # type: ignore[union-attr]
        if next_frame is None or not retry_poor:
            break
        jobs = [(i, next_frame) for i, p in enumerate(prepared) if _is_poor(p, best[i])]
    results = []
    for points, p, outcome in zip(point_sets, prepared, best, strict=True):
        if p is None or outcome is None:
            results.append(FitResult.failed(len(points)))
            continue
        cost, sq, ok = outcome
        error = float(radial_errors(sq, p.points).mean())
        results.append(FitResult(sq, error, cost, ok and np.isfinite(error), len(p.points)))
    return results
