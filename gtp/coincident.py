"""Coincident faces, and a first hit on them that does not depend on the CPU.

Some meshes hold two faces in one plane, facing opposite ways, over the same area: a wall of zero
thickness, or two bodies unioned face to face (a CAD export, a door handle glued to its plate). A ray
meets both at the same distance. Embree computes in float32 and reports whichever its traversal meets
first, and that differs between its AVX-512 and AVX2 code (measured: 11 of 1,836 planning rays on the
door handle of the shared meshes, every one between two such faces). The face decides the contact's
normal, so a grasp's quality, and then which grasps are kept, moved from machine to machine.

`CoincidentFaces` finds those pairs once per mesh, and `choose` settles a hit on one of them in float64
by one rule: of the faces of the pair (or group) that the ray meets at the reported distance, the one
facing the ray, then the lowest index. Only elementwise numpy operations are used (no BLAS, no sums
whose order a library chooses), so the choice is the same on any machine. Pure: numpy and numba.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from gtp import tol

# Barycentric slack of "the ray meets this face": a point on an edge meets both faces of the edge.
_INSIDE = 1e-9


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of (m, 3) arrays, in a fixed order of operations."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


class CoincidentFaces:
    """For each face, the faces lying in its plane with the opposite facing and overlapping boxes.

    triangles : (f, 3, 3) float
    normals   : (f, 3) float unit face normals
    scale     : the mesh's bounding diagonal (tolerances are relative to it)
    """

    def __init__(self, triangles: np.ndarray, normals: np.ndarray, scale: float):
        self.triangles = np.asarray(triangles, dtype=np.float64)
        self.normals = np.asarray(normals, dtype=np.float64)
        self.slack = tol.COINCIDENT * scale
        pairs = _pairs(self.triangles, self.normals, self.slack)
        n = len(self.triangles)
        both = np.concatenate([pairs, pairs[:, ::-1]]) if len(pairs) else np.zeros((0, 2), dtype=np.int64)
        both = both[np.lexsort((both[:, 1], both[:, 0]))]
        self.offsets = np.searchsorted(both[:, 0], np.arange(n + 1)).astype(np.int64)
        self.members = both[:, 1].astype(np.int64)
        self.has_any = np.diff(self.offsets) > 0

    def __bool__(self) -> bool:
        return bool(len(self.members))

    def choose(
        self, origins: np.ndarray, directions: np.ndarray, locations: np.ndarray, faces: np.ndarray
    ) -> np.ndarray:
        """The rows whose face and location were changed in place: hits (faces >= 0) on a face with
        coincident partners move to the partner the rule chooses, located on its plane.

        origins, directions : (m, 3) float, directions unit
        locations           : (m, 3) float hit points (NaN where no hit); changed in place
        faces               : (m,) int hit faces (-1 where no hit); changed in place
        """
        rows = np.nonzero((faces >= 0) & self.has_any[np.maximum(faces, 0)])[0]
        if len(rows) == 0:
            return rows
        own = faces[rows]
        counts = self.offsets[own + 1] - self.offsets[own]
        # Candidate pairs (ray, face): every ray with its own face first, then its face's partners.
        ray = np.concatenate([rows, np.repeat(rows, counts)])
        starts = np.repeat(self.offsets[own], counts)
        within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        face = np.concatenate([own, self.members[starts + within]])
        distance = _dot(locations[ray] - origins[ray], directions[ray])
        meets = self._meets(origins[ray], directions[ray], face, distance)
        meets[: len(rows)] = True
        ray, face = ray[meets], face[meets]
        away = _dot(self.normals[face], directions[ray]) >= 0.0  # facing away from the ray
        order = np.lexsort((face, away, ray))
        first = order[np.r_[True, ray[order][1:] != ray[order][:-1]]]
        chosen_ray, chosen = ray[first], face[first]
        moved = chosen != faces[chosen_ray]
        chosen_ray, chosen = chosen_ray[moved], chosen[moved]
        if len(chosen_ray):
            o, d, n = origins[chosen_ray], directions[chosen_ray], self.normals[chosen]
            t = _dot(self.triangles[chosen, 0] - o, n) / _dot(d, n)
            locations[chosen_ray] = d * t[:, None] + o
            faces[chosen_ray] = chosen
        return chosen_ray

    def _meets(self, o: np.ndarray, d: np.ndarray, face: np.ndarray, distance: np.ndarray) -> np.ndarray:
        """(k,) bool: the ray meets the face (Moller-Trumbore in float64) within slack of distance."""
        tri = self.triangles[face]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        p = np.cross(d, e2)
        det = _dot(e1, p)
        ok = np.abs(det) > tol.TINY * self.slack
        inv = 1.0 / np.where(ok, det, 1.0)
        s = o - tri[:, 0]
        u = _dot(s, p) * inv
        q = np.cross(s, e1)
        v = _dot(d, q) * inv
        t = _dot(e2, q) * inv
        inside = (u >= -_INSIDE) & (v >= -_INSIDE) & (u + v <= 1.0 + _INSIDE)
        return ok & inside & (np.abs(t - distance) <= self.slack)


def _pairs(triangles: np.ndarray, normals: np.ndarray, slack: float) -> np.ndarray:
    """(p, 2) int face pairs (i < j), opposite facing, whose planes agree (unit normals up to sign within
    tol.COINCIDENT, offsets within slack) and whose boxes overlap within slack."""
    if len(triangles) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    # A plane up to facing: the normal signed so that its largest component is positive, and its offset.
    largest = np.abs(normals).argmax(axis=1)
    sign = np.where(normals[np.arange(len(normals)), largest] < 0, -1.0, 1.0)
    canonical = np.ascontiguousarray(normals * sign[:, None])
    offset = _dot(triangles[:, 0], canonical)
    usable = np.abs(normals).max(axis=1) > 0.0  # a degenerate face has no plane
    up = np.nonzero(usable & (sign > 0))[0]
    down = np.nonzero(usable & (sign < 0))[0]
    if len(up) == 0 or len(down) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    up, down = up[np.argsort(offset[up], kind="stable")], down[np.argsort(offset[down], kind="stable")]
    found = _sweep(up, down, offset, canonical, np.ascontiguousarray(triangles), slack, tol.COINCIDENT)
    return np.sort(found, axis=1)


@njit(cache=True, nogil=True)
def _sweep(
    up: np.ndarray,
    down: np.ndarray,
    offset: np.ndarray,
    canonical: np.ndarray,
    triangles: np.ndarray,
    slack: float,
    turn: float,
) -> np.ndarray:
    """(k, 2) int (u, d) of the faces up and down (each sorted by offset) whose offsets differ by at most
    slack, whose canonical normals differ by at most turn in every component, and whose boxes meet
    within slack. Comparisons only: no rounding to differ between machines."""
    out = np.empty((16, 2), dtype=np.int64)
    k = 0
    start = 0
    for a in up:
        while start < len(down) and offset[down[start]] < offset[a] - slack:
            start += 1
        j = start
        while j < len(down) and offset[down[j]] <= offset[a] + slack:
            b = down[j]
            j += 1
            if not _same_plane_boxes_meet(a, b, canonical, triangles, slack, turn):
                continue
            if k == len(out):
                grown = np.empty((2 * len(out), 2), dtype=np.int64)
                grown[:k] = out
                out = grown
            out[k, 0], out[k, 1] = a, b
            k += 1
    return out[:k].copy()


@njit(cache=True, nogil=True)
def _same_plane_boxes_meet(
    a: int, b: int, canonical: np.ndarray, triangles: np.ndarray, slack: float, turn: float
) -> bool:
    for c in range(3):
        if abs(canonical[a, c] - canonical[b, c]) > turn:
            return False
    for c in range(3):
        low_a = min(triangles[a, 0, c], triangles[a, 1, c], triangles[a, 2, c])
        high_a = max(triangles[a, 0, c], triangles[a, 1, c], triangles[a, 2, c])
        low_b = min(triangles[b, 0, c], triangles[b, 1, c], triangles[b, 2, c])
        high_b = max(triangles[b, 0, c], triangles[b, 1, c], triangles[b, 2, c])
        if low_a - slack > high_b + slack or low_b - slack > high_a + slack:
            return False
    return True


def warm_up() -> None:
    """Compile (or load from numba's disk cache) the pair sweep now rather than in the first caster."""
    square = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0.0, 0, 0], [0, 1, 0], [1, 0, 0]]])
    _pairs(square, np.array([[0.0, 0, 1], [0, 0, -1]]), 1e-6)
