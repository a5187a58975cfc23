"""Laying one part onto another: the 24 box layouts, Kabsch and trimmed rigid ICP of surface samples."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from gtp.budget import check_budget
from gtp.superquadric import Superquadric

# ICP steps, surface points used (at most), points used to screen the 24 layouts, and the share of
# the best point pairs ICP fits (the worst are ignored: parts rarely overlap everywhere).
ICP_ITERATIONS = 10
MAX_ALIGN_POINTS = 400
SCREEN_POINTS = 120
KEEP_SHARE = 0.8
# ICP stops when a step improves the residual by less than this fraction of it.
ICP_CONVERGED = 1e-3


def _proper_axis_maps() -> np.ndarray:
    """(24, 3, 3) float signed permutation matrices of determinant +1: every way to lay one box on another."""
    maps = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[list(perm), range(3)] = signs
            if np.linalg.det(m) > 0:
                maps.append(m)
    return np.stack(maps)


AXIS_MAPS = _proper_axis_maps()


@dataclass(frozen=True)
class PartAlignment:
    """An affine map from the stored part onto the query part: x -> linear @ x + offset.

    It lays the stored part's superquadric box onto the query part's box (scale-aware, through each
    part's normalised coordinates), choosing among the box's symmetric layouts the one whose surface
    points overlay best, then refines it by rigid ICP of the two surface samples.
    residual : mean distance of the mapped stored points to the query points, query units
    """

    linear: np.ndarray
    offset: np.ndarray
    residual: float

    @classmethod
    def identity(cls) -> PartAlignment:
        return cls(np.eye(3), np.zeros(3), 0.0)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) float the points mapped onto the query part."""
        return points @ self.linear.T + self.offset


def subsample(points: np.ndarray, n: int) -> np.ndarray:
    """At most n of the (m, 3) points, evenly spaced through their order (deterministic)."""
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).astype(np.int64)]


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation best moving (n, 3) source onto (n, 3) target (least squares)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rotation, ct - rotation @ cs


def _best_layout(
    source: Superquadric, src: np.ndarray, target: Superquadric, dst: np.ndarray
) -> PartAlignment:
    """The box layout whose mapped surface sample overlays the target's best, both ways."""
    normalise = np.diag(1.0 / source.scale) @ source.rotation.T  # world -> unit box of the source
    src_screen = subsample(src, SCREEN_POINTS)
    dst_screen = subsample(dst, SCREEN_POINTS)
    linears = target.rotation @ np.diag(target.scale) @ AXIS_MAPS @ normalise  # (24, 3, 3)
    offsets = target.translation - linears @ source.translation  # (24, 3)
    best: PartAlignment | None = None
    for linear, offset in zip(linears, offsets, strict=True):
        mapped = src_screen @ linear.T + offset
        # Nearest-point distances both ways from one table of squared distances, summed per coordinate
        # in the order a k-d tree sums them: the same numbers, without building a tree per layout.
        forward_sq, backward_sq = _nearest_squared(np.ascontiguousarray(mapped), dst_screen)
        forward = np.sqrt(forward_sq).mean()
        backward = np.sqrt(backward_sq).mean()
        score = 0.5 * (forward + backward)
        if best is None or score < best.residual:
            best = PartAlignment(linear, offset, float(score))
    assert best is not None
    return best


@njit(cache=True, nogil=True)
def _nearest_squared(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n,) squared distance from each of (n, 3) a to its nearest of (m, 3) b, and (m,) the other way;
    each squared distance summed x, y, z in that order, as a k-d tree sums it."""
    forward = np.full(len(a), np.inf)
    backward = np.full(len(b), np.inf)
    for i in range(len(a)):
        for j in range(len(b)):
            dx, dy, dz = a[i, 0] - b[j, 0], a[i, 1] - b[j, 1], a[i, 2] - b[j, 2]
            squared = dx * dx + dy * dy + dz * dz
            forward[i] = min(forward[i], squared)
            backward[j] = min(backward[j], squared)
    return forward, backward


def _trimmed_icp(start: PartAlignment, src: np.ndarray, dst: np.ndarray) -> PartAlignment:
    """The start alignment refined by rigid ICP steps on the best KEEP_SHARE of the point pairs."""
    tree = cKDTree(dst)
    linear, offset = start.linear, start.offset
    distance, nearest = tree.query(src @ linear.T + offset)
    residual = float(distance.mean())
    cut = int(KEEP_SHARE * (len(distance) - 1))
    for _ in range(ICP_ITERATIONS):
        check_budget()
        mapped = src @ linear.T + offset
        keep = distance <= np.partition(distance, cut)[cut]
        rotation, shift = kabsch(mapped[keep], dst[nearest[keep]])
        new_linear, new_offset = rotation @ linear, rotation @ offset + shift
        new_distance, new_nearest = tree.query(src @ new_linear.T + new_offset)
        new_residual = float(new_distance.mean())
        if new_residual >= residual:
            break
        linear, offset, distance, nearest = new_linear, new_offset, new_distance, new_nearest
        improved = residual - new_residual
        residual = new_residual
        if improved < ICP_CONVERGED * residual:
            break
    return PartAlignment(linear, offset, residual)


def align_parts(
    source: Superquadric, source_points: np.ndarray, target: Superquadric, target_points: np.ndarray
) -> PartAlignment:
    """PartAlignment of a stored part onto a query part from their superquadrics and surface samples.

    source_points, target_points : (n_s, 3), (n_t, 3) float surface samples of each part, own frames
    """
    src = subsample(np.asarray(source_points, dtype=np.float64), MAX_ALIGN_POINTS)
    dst = subsample(np.asarray(target_points, dtype=np.float64), MAX_ALIGN_POINTS)
    return _trimmed_icp(_best_layout(source, src, target, dst), src, dst)


def warm_up() -> None:
    """Compile (or load from numba's disk cache) the nearest-point table now rather than in a request."""
    points = np.zeros((2, 3))
    _nearest_squared(points, points)
