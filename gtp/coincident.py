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
whose order a library chooses), so the choice is the same on any machine. Pure: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gtp import tol

# Groups of faces at one plane level up to this size are paired all at once; larger ones in blocks.
_SMALL_GROUP = 64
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
    tol.COINCIDENT, offsets within slack) and whose boxes overlap within slack.

    Candidates are faces in one bin of plane offset, on two grids of bins of width slack half a bin
    apart, so every pair whose offsets differ by less than slack / 2 is found."""
    n = len(triangles)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    # A plane up to facing: the normal signed so that its largest component is positive, and its offset.
    sign = np.where(np.take_along_axis(normals, np.abs(normals).argmax(axis=1)[:, None], 1)[:, 0] < 0, -1, 1)
    canonical = normals * sign[:, None]
    offset = _dot(triangles[:, 0], canonical)
    usable = np.abs(normals).max(axis=1) > 0.0  # a degenerate face has no plane
    plane = _Planes(triangles, canonical, offset, sign, usable, slack)
    # Bins are monotone in the offset, so one sort orders the faces for both grids.
    order = np.argsort(offset, kind="stable")
    found = [plane.pairs(order, np.floor(offset[order] / slack + shift)) for shift in (0.0, 0.5)]
    return np.unique(np.sort(np.concatenate(found), axis=1), axis=0)


@dataclass(frozen=True)
class _Planes:
    """Each face's plane (canonical unit normal, offset), facing (+1, -1) and box, for pairing."""

    triangles: np.ndarray
    canonical: np.ndarray
    offset: np.ndarray
    sign: np.ndarray
    usable: np.ndarray
    slack: float

    def pairs(self, by_level: np.ndarray, sorted_level: np.ndarray) -> np.ndarray:
        """(k, 2) the pairs among faces of one level (bin of offset); by_level orders the faces by level,
        sorted_level is their level in that order."""
        n = len(by_level)
        starts = np.nonzero(np.r_[True, sorted_level[1:] != sorted_level[:-1]])[0]
        ends = np.r_[starts[1:], n]
        facing = self.sign[by_level]
        # Only levels holding both facings can hold a pair.
        mixed = np.minimum.reduceat(facing, starts) != np.maximum.reduceat(facing, starts)
        small = mixed & (ends - starts <= _SMALL_GROUP)
        found = [self._small_groups(by_level, starts[small], ends[small])]
        for start, end in zip(starts[mixed & ~small], ends[mixed & ~small], strict=True):
            members = by_level[start:end]
            up, down = members[self.sign[members] > 0], members[self.sign[members] < 0]
            for first in range(0, len(up), 512):
                a = up[first : first + 512]
                found.append(self._overlapping(np.repeat(a, len(down)), np.tile(down, len(a))))
        return np.concatenate(found)

    def _small_groups(self, order: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """The pairs within each of many small groups order[start:end], all at once."""
        sizes = ends - starts
        # Every (p, q) of positions of one group: each position p repeated by its group's size, against
        # every position q of its group.
        positions = np.repeat(starts - (np.cumsum(sizes) - sizes), sizes) + np.arange(sizes.sum())
        size_of = np.repeat(sizes, sizes)
        p = np.repeat(positions, size_of)
        block = np.repeat(np.cumsum(size_of) - size_of, size_of)
        q = np.repeat(np.repeat(starts, sizes), size_of) + np.arange(len(p)) - block
        first, second = order[p], order[q]
        return self._overlapping(first[self.sign[first] > 0], second[self.sign[first] > 0])

    def _overlapping(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(k, 2) int the pairs (a, b), a facing up and b down, both usable, in one plane, boxes meeting."""
        keep = (self.sign[b] < 0) & self.usable[a] & self.usable[b]
        a, b = a[keep], b[keep]
        ta, tb = self.triangles[a], self.triangles[b]
        s = self.slack
        apart = (ta.min(axis=1) - s > tb.max(axis=1) + s) | (tb.min(axis=1) - s > ta.max(axis=1) + s)
        same = (np.abs(self.canonical[a] - self.canonical[b]) <= tol.COINCIDENT).all(axis=1)
        same &= np.abs(self.offset[a] - self.offset[b]) <= s
        keep = ~apart.any(axis=1) & same
        return np.column_stack([a[keep], b[keep]]).astype(np.int64)
