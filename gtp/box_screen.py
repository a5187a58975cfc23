"""Which gripper boxes certainly hit, or certainly miss, a mesh's triangles: a screen in front of fcl.

fcl answers every box-against-mesh question the screen cannot settle, so the answers stay fcl's. For a
box and one triangle the separating-axis test (the box's three face normals, the triangle's normal and
the nine cross products of box axes with triangle edges) is exact: the two intersect exactly when no
axis separates them. The screen trusts it only away from the boundary. A triangle is certainly apart
when some axis shows a gap wider than `eps`, certainly met when every axis shows an overlap deeper than
`eps` and no cross product is too short to be an axis; anything else is unsure. A box certainly hits
when it certainly meets one triangle, certainly misses when it is certainly apart from every triangle
its bounds can reach, and goes to fcl otherwise: a contact within `eps` of grazing, or a degenerate axis.

The triangles a box can reach come from the cells of a regular grid (gtp.poses.TriangleGrid) that its
bounds, grown by 2 eps, cover; a triangle registered in none of them is at least that far away.
Compiled with numba, one box at a time; tests/gtp/test_box_screen.py compares it with fcl box by box.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

APART, HIT, UNSURE, SKIPPED = 0, 1, 2, 3
# A cross product of a box axis and a triangle edge shorter than this fraction of the edge is no axis.
_DEGENERATE = 1e-9


@njit(cache=True, nogil=True)
def _axis_gap(ax: float, ay: float, az: float, p: np.ndarray, h: np.ndarray) -> float:
    """The gap (negative: overlap) between the box [-h, h] and the triangle p (3, 3) along unit-less
    axis a, in lengths (the projections divided by |a|)."""
    q0 = ax * p[0, 0] + ay * p[0, 1] + az * p[0, 2]
    q1 = ax * p[1, 0] + ay * p[1, 1] + az * p[1, 2]
    q2 = ax * p[2, 0] + ay * p[2, 1] + az * p[2, 2]
    low, high = min(q0, q1, q2), max(q0, q1, q2)
    r = h[0] * abs(ax) + h[1] * abs(ay) + h[2] * abs(az)
    return max(low - r, -r - high) / math.sqrt(ax * ax + ay * ay + az * az)


@njit(cache=True, nogil=True)
def _box_triangle(p: np.ndarray, h: np.ndarray, eps: float) -> int:
    """APART, HIT or UNSURE for the triangle p (3, 3), in the box's frame, and the box [-h, h]."""
    gap = -math.inf
    for k in range(3):  # the box's face normals
        low = min(p[0, k], p[1, k], p[2, k])
        high = max(p[0, k], p[1, k], p[2, k])
        gap = max(gap, low - h[k], -h[k] - high)
    if gap > eps:
        return APART
    e = np.empty((3, 3))
    for j in range(3):
        for k in range(3):
            e[j, k] = p[(j + 1) % 3, k] - p[j, k]
    nx = e[0, 1] * e[1, 2] - e[0, 2] * e[1, 1]
    ny = e[0, 2] * e[1, 0] - e[0, 0] * e[1, 2]
    nz = e[0, 0] * e[1, 1] - e[0, 1] * e[1, 0]
    degenerate = False
    if nx * nx + ny * ny + nz * nz > 0.0:
        gap = max(gap, _axis_gap(nx, ny, nz, p, h))
        if gap > eps:
            return APART
    else:
        degenerate = True
    for j in range(3):
        fx, fy, fz = e[j, 0], e[j, 1], e[j, 2]
        floor = (_DEGENERATE * _DEGENERATE) * (fx * fx + fy * fy + fz * fz)
        # box axis k crossed with edge j: x × f = (0, -fz, fy), y × f = (fz, 0, -fx), z × f = (-fy, fx, 0)
        for ax, ay, az in ((0.0, -fz, fy), (fz, 0.0, -fx), (-fy, fx, 0.0)):
            if ax * ax + ay * ay + az * az <= floor:
                degenerate = True
                continue
            gap = max(gap, _axis_gap(ax, ay, az, p, h))
            if gap > eps:
                return APART
    if gap < -eps and not degenerate:
        return HIT
    return UNSURE


_BLOCK = 4  # cells per side of the blocks the screen skips whole when they hold no triangle in reach


@njit(cache=True, nogil=True)
def _region_apart(
    lo: np.ndarray,
    hi: np.ndarray,
    rot: np.ndarray,
    t: np.ndarray,
    h: np.ndarray,
    low: np.ndarray,
    cell: float,
    eps: float,
) -> bool:
    """The box (mesh_from_box rot, t; half extents h) is more than 2 eps from the cells lo <= ijk < hi
    along one of the box's own axes: no triangle held only by those cells can come within eps of it."""
    r0, r1, r2 = (hi[0] - lo[0]) * cell / 2, (hi[1] - lo[1]) * cell / 2, (hi[2] - lo[2]) * cell / 2
    c0 = low[0] + lo[0] * cell + r0 - t[0]
    c1 = low[1] + lo[1] * cell + r1 - t[1]
    c2 = low[2] + lo[2] * cell + r2 - t[2]
    for a in range(3):  # the region's centre and radius along box axis a (column a of rot)
        ux, uy, uz = rot[0, a], rot[1, a], rot[2, a]
        if abs(c0 * ux + c1 * uy + c2 * uz) > h[a] + r0 * abs(ux) + r1 * abs(uy) + r2 * abs(uz) + 2.0 * eps:
            return True
    return False


@njit(cache=True, nogil=True)
def _touched(table: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
    """How many cells lo <= ijk < hi some triangle touches, from the summed table."""
    return (
        table[hi[0], hi[1], hi[2]] - table[lo[0], hi[1], hi[2]] - table[hi[0], lo[1], hi[2]]
        - table[hi[0], hi[1], lo[2]] + table[lo[0], lo[1], hi[2]] + table[lo[0], hi[1], lo[2]]
        + table[hi[0], lo[1], lo[2]] - table[lo[0], lo[1], lo[2]]
    )  # fmt: skip


@njit(cache=True, nogil=True)
def touched_counts(table: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(n,) int per row of the (n, 3) cell ranges lo <= ijk < hi: how many cells some triangle touches."""
    counts = np.empty(len(lo), dtype=np.int64)
    for i in range(len(lo)):
        counts[i] = _touched(table, lo[i], hi[i])
    return counts


@njit(cache=True, nogil=True)
def _cell_range(
    rot: np.ndarray,
    t: np.ndarray,
    h: np.ndarray,
    low: np.ndarray,
    cell: float,
    dims: np.ndarray,
    eps: float,
    first: np.ndarray,
    last: np.ndarray,
) -> bool:
    """The grid cells first..last (inclusive, written) that the box's bounds grown by 2 eps cover; False
    when those bounds lie wholly outside the grid, so that no triangle is near."""
    outside = False
    for a in range(3):
        reach = abs(rot[a, 0]) * h[0] + abs(rot[a, 1]) * h[1] + abs(rot[a, 2]) * h[2] + 2.0 * eps
        lo = math.floor((t[a] - reach - low[a]) / cell)
        hi = math.floor((t[a] + reach - low[a]) / cell)
        outside = outside or hi < 0 or lo > dims[a] - 1
        first[a] = min(max(lo, 0), dims[a] - 1)
        last[a] = min(max(hi, 0), dims[a] - 1)
    return not outside


@njit(cache=True, nogil=True)
def _one_box(
    stamp: int,
    rot: np.ndarray,
    t: np.ndarray,
    h: np.ndarray,
    first: np.ndarray,
    last: np.ndarray,
    triangles: np.ndarray,
    starts: np.ndarray,
    members: np.ndarray,
    table: np.ndarray,
    low: np.ndarray,
    cell: float,
    dims: np.ndarray,
    eps: float,
    seen: np.ndarray,
    work: np.ndarray,
    keep: np.ndarray,
) -> int:
    """APART, HIT or UNSURE for one box against the triangles of the cells first <= ijk <= last.

    seen: (f,) the stamp of the box each triangle was last tested against; work (4, 3): scratch.
    keep: empty, or (f + 1,) zeros where the box's UNSURE triangles are written, their count last.
    """
    answer = APART
    p = np.empty((3, 3))
    lo, hi, one, two = work[0], work[1], work[2], work[3]
    for bi in range(first[0], last[0] + 1, _BLOCK):
        for bj in range(first[1], last[1] + 1, _BLOCK):
            for bk in range(first[2], last[2] + 1, _BLOCK):
                lo[0], lo[1], lo[2] = bi, bj, bk
                hi[0] = min(bi + _BLOCK, last[0] + 1)
                hi[1] = min(bj + _BLOCK, last[1] + 1)
                hi[2] = min(bk + _BLOCK, last[2] + 1)
                if _touched(table, lo, hi) == 0 or _region_apart(lo, hi, rot, t, h, low, cell, eps):
                    continue
                for i in range(lo[0], hi[0]):
                    for j in range(lo[1], hi[1]):
                        for k in range(lo[2], hi[2]):
                            flat = (i * dims[1] + j) * dims[2] + k
                            if starts[flat] == starts[flat + 1]:
                                continue
                            one[0], one[1], one[2] = i, j, k
                            two[0], two[1], two[2] = i + 1, j + 1, k + 1
                            if _region_apart(one, two, rot, t, h, low, cell, eps):
                                continue
                            for m in range(starts[flat], starts[flat + 1]):
                                f = members[m]
                                if seen[f] == stamp:
                                    continue
                                seen[f] = stamp
                                for v in range(3):  # the vertex in the box frame: rot^T (vertex - t)
                                    dx = triangles[f, v, 0] - t[0]
                                    dy = triangles[f, v, 1] - t[1]
                                    dz = triangles[f, v, 2] - t[2]
                                    for a in range(3):
                                        p[v, a] = rot[0, a] * dx + rot[1, a] * dy + rot[2, a] * dz
                                state = _box_triangle(p, h, eps)
                                if state == HIT:
                                    return HIT
                                if state == UNSURE:
                                    answer = UNSURE
                                    if len(keep):
                                        keep[keep[-1]] = f
                                        keep[-1] += 1
    return answer


@njit(cache=True, nogil=True)
def screen_boxes(
    rows: np.ndarray, rotations: np.ndarray, translations: np.ndarray, halves: np.ndarray, grid: tuple
) -> np.ndarray:
    """(n,) int8 APART, HIT, UNSURE or SKIPPED for n boxes against a mesh's triangles.

    rows (n,): the pose each box belongs to, a pose's boxes side by side; once one of a pose's boxes
    hits, the pose's later boxes are SKIPPED (the pose collides whatever they do).
    rotations (n, 3, 3), translations (n, 3): mesh_from_box; halves (n, 3): half extents.
    grid: TriangleGrid.screen_arrays, (triangles (f, 3, 3), starts (c + 1,), members, table, low (3,),
    cell, dims (3,), eps): the triangles of flat cell i are members[starts[i]:starts[i + 1]], and table,
    the grid's summed count of touched cells, skips blocks of empty cells.
    """
    n = len(rotations)
    out = np.zeros(n, dtype=np.int8)
    seen = np.full(len(grid[0]), -1, dtype=np.int64)
    keep = np.empty(0, dtype=np.int64)
    for b in range(n):
        if b > 0 and rows[b] == rows[b - 1] and (out[b - 1] == HIT or out[b - 1] == SKIPPED):
            out[b] = SKIPPED
            continue
        out[b] = _screen_one(b, rotations[b], translations[b], halves[b], grid, seen, keep)
    return out


@njit(cache=True, nogil=True)
def unsure_triangles(
    rotation: np.ndarray, translation: np.ndarray, half: np.ndarray, grid: tuple
) -> np.ndarray:
    """The triangles that one box, which screen_boxes found UNSURE, is unsure of (arguments as there).

    Every other triangle is more than eps from the box, so fcl answers for the box against these alone
    as it would against the whole mesh.
    """
    keep = np.zeros(len(grid[0]) + 1, dtype=np.int64)
    _screen_one(0, rotation, translation, half, grid, np.full(len(grid[0]), -1, dtype=np.int64), keep)
    return keep[: keep[-1]].copy()


@njit(cache=True, nogil=True)
def _screen_one(
    stamp: int, rot: np.ndarray, t: np.ndarray, h: np.ndarray, grid: tuple, seen: np.ndarray, keep: np.ndarray
) -> int:
    """APART, HIT or UNSURE for one box (_one_box over the cells its grown bounds cover)."""
    triangles, starts, members, table, low, cell, dims, eps = grid
    first = np.empty(3, dtype=np.int64)
    last = np.empty(3, dtype=np.int64)
    if not _cell_range(rot, t, h, low, cell, dims, eps, first, last):
        return APART
    work = np.empty((4, 3), dtype=np.int64)
    return _one_box(
        stamp,
        rot,
        t,
        h,
        first,
        last,
        triangles,
        starts,
        members,
        table,
        low,
        cell,
        dims,
        eps,
        seen,
        work,
        keep,
    )


def cell_members(first: np.ndarray, last: np.ndarray, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, members) of the flat cells of a grid of dims (3,) from each triangle's (f, 3) first and
    last cell: the triangles whose bounds touch cell i are members[starts[i]:starts[i + 1]], in order."""
    spans = last - first + 1  # (f, 3)
    counts = np.prod(spans, axis=1)
    owner = np.repeat(np.arange(len(first)), counts)
    offset = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    sx, sy = spans[owner, 1] * spans[owner, 2], spans[owner, 2]
    ijk = first[owner] + np.stack([offset // sx, (offset % sx) // sy, offset % sy], axis=1)
    flat = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    order = np.argsort(flat, kind="stable")
    starts = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=int(np.prod(dims))), out=starts[1:])
    return starts, owner[order].astype(np.int64)


def warm_up() -> None:
    """Compile (or load from numba's disk cache) the screen now rather than in the first pose search."""
    triangles = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])
    one = np.zeros((1, 3), dtype=np.int64)
    starts, members = cell_members(one, one, np.ones(3, dtype=np.int64))
    table = np.zeros((2, 2, 2), dtype=np.int64)
    table[1, 1, 1] = 1
    grid = (triangles, starts, members, table, np.zeros(3), 1.0, np.ones(3, dtype=np.int64), 1e-6)
    screen_boxes(np.zeros(1, dtype=np.int64), np.eye(3)[None], np.zeros((1, 3)), np.ones((1, 3)), grid)
    unsure_triangles(np.eye(3), np.zeros(3), np.ones(3), grid)
    touched_counts(table, one, one + 1)
