"""A mesh's own frame and a surface sample that depend on its surface alone.

Both are what segmentation works on, so that its cut is a property of the object rather than of the
file it came in: the same whatever the order of the faces and vertices, the object's pose, how finely
the surface is triangulated, and any seed.

- `surface_frame`: the centre and principal axes of the surface (area moments, exact per triangle, so
  the same for any triangulation of the same surface), each axis signed by the surface's skew along it;
  where the axes are not determined (a surface of revolution, a sphere) they are set by the surface's
  farthest point, which any triangulation has as a vertex.
- `surface_sample`: the crossings of the surface with three families of parallel lines on a square grid
  in that frame (one family along each axis, every crossing kept): a blue-noise sample, no two points of
  a family closer than the grid step across it, with nothing drawn at random.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from numba import njit

from gtp import tol

# Relative gap under which two principal moments count as equal (the surface is symmetric about the
# axis they share) and skew under which a direction counts as symmetric.
_DEGENERATE = 1e-10


@dataclass(frozen=True)
class SurfaceFrame:
    """The surface's own frame: local = (world - centre) @ rotation.T.

    rotation : (3, 3) float, rows the frame's axes in the world (a proper rotation), the axis of the
               largest second moment first
    centre   : (3,) float, the surface's area centroid
    diagonal : the length of the diagonal of the surface's bounding box in this frame
    """

    rotation: np.ndarray
    centre: np.ndarray
    diagonal: float

    def to_local(self, points: np.ndarray) -> np.ndarray:
        # einsum, not BLAS: the same bits in every process, however many threads BLAS would use.
        return np.einsum("...j,kj->...k", np.asarray(points, dtype=np.float64) - self.centre, self.rotation)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        return np.einsum("...j,jk->...k", np.asarray(points, dtype=np.float64), self.rotation) + self.centre


def _moments(triangles: np.ndarray, areas: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(3,) centroid, (3, 3) second moment about it (per unit area) and (f, 3, 3) centred triangles."""
    total = areas.sum()
    centre = (areas[:, None] * triangles.mean(axis=1)).sum(axis=0) / total
    v = triangles - centre
    s = v.sum(axis=1)
    # The integral of x x^T over a triangle is area / 12 * (sum of v_i v_i^T + s s^T), s = v_1 + v_2 + v_3.
    corners = v.reshape(-1, 3)
    weighted = np.repeat(areas, 3)[:, None] * corners
    second = (np.einsum("ij,ik->jk", weighted, corners) + np.einsum("ij,ik->jk", areas[:, None] * s, s)) / (
        12.0 * total
    )
    return centre, second, v


def _skew(v: np.ndarray, areas: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(k,) third moment of the surface along each of the (k, 3) axes, per unit area (the triangles v
    already centred)."""
    p = np.einsum("fij,kj->fik", v, axes)  # (f, 3, k)
    # The integral of p^3 over a triangle is area / 10 * h_3(p_1, p_2, p_3), h_3 the complete
    # homogeneous symmetric polynomial of degree 3.
    s = p.sum(axis=1)
    h3 = (s**3 + 2.0 * (p**3).sum(axis=1) - 3.0 * p.prod(axis=1)) / 3.0
    return (areas[:, None] * h3).sum(axis=0) / (10.0 * areas.sum())


def _farthest(v: np.ndarray, along: np.ndarray | None) -> np.ndarray:
    """Unit direction from the centre (or, with along, from that axis) to the surface's farthest point."""
    corners = v.reshape(-1, 3)
    if along is not None:
        corners = corners - np.outer(np.einsum("ij,j->i", corners, along), along)
    far = corners[int(np.argmax(np.einsum("ij,ij->i", corners, corners)))]
    return far / max(float(np.linalg.norm(far)), tol.TINY)


def settle_eigenvectors(values: np.ndarray, vectors: np.ndarray, rel: float = 1e-6) -> np.ndarray:
    """(3, 3) the eigenvectors (columns, for ascending values) with the basis of every eigenspace of
    (near-)equal values set by the coordinate axes, and each vector's largest component positive.

    Within such an eigenspace any basis is an eigenbasis and the solver's pick follows rounding noise;
    the one nearest the coordinate axes is the same for the same points however they were computed.
    """
    vectors = np.array(vectors, dtype=np.float64)
    spread = max(float(np.max(np.abs(values))), tol.TINY)
    start = 0
    for end in range(1, 4):
        if end < 3 and values[end] - values[end - 1] <= rel * spread:
            continue
        if end - start > 1:
            span = vectors[:, start:end]
            projector = span @ span.T
            basis: list[np.ndarray] = []
            for _ in range(end - start):
                candidates = projector.copy()  # columns: the coordinate axes projected into the span
                for u in basis:
                    candidates -= np.outer(u, u @ candidates)
                norms = np.linalg.norm(candidates, axis=0)
                basis.append(candidates[:, int(np.argmax(norms))] / norms.max())
            vectors[:, start:end] = np.column_stack(basis)
        start = end
    largest = vectors[np.argmax(np.abs(vectors), axis=0), np.arange(3)]
    return vectors * np.where(largest < 0, -1.0, 1.0)


def surface_frame(mesh: trimesh.Trimesh) -> SurfaceFrame:
    """The surface's centre and principal axes (see the module docstring)."""
    return frame_of(_triangles(mesh))


def _triangles(mesh: trimesh.Trimesh) -> np.ndarray:
    """(f, 3, 3) float the mesh's triangles in canonical order (canonical_triangles), from its vertices and
    faces alone (no cached property)."""
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    return canonical_triangles(vertices[np.asarray(mesh.faces, dtype=np.int64)])


def canonical_triangles(triangles: np.ndarray) -> np.ndarray:
    """(f, 3, 3) the same triangles in an order set by their coordinates alone: each one's corners turned
    (keeping its orientation) to start at its lexicographically smallest corner, the triangles then sorted
    by their nine coordinates. Every sum over the surface then adds in the same order, to the same bits,
    whatever order the faces and vertices came in."""
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    if len(tri) == 0:
        return tri
    corners = tri.reshape(-1, 3)
    rank = np.empty(len(corners), dtype=np.int64)
    rank[np.lexsort((corners[:, 2], corners[:, 1], corners[:, 0]))] = np.arange(len(corners))
    start = np.argmin(rank.reshape(-1, 3), axis=1)
    turned = np.take_along_axis(tri, ((start[:, None] + np.arange(3)) % 3)[:, :, None], axis=1)
    flat = turned.reshape(-1, 9)
    return turned[np.lexsort(flat.T[::-1])]


def _areas(triangles: np.ndarray) -> np.ndarray:
    return (
        np.linalg.norm(np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1)
        / 2
    )


def frame_of(triangles: np.ndarray) -> SurfaceFrame:
    """surface_frame of the surface of the (f, 3, 3) float triangles."""
    areas = _areas(triangles)
    centre, second, v = _moments(triangles, areas)
    values, vectors = np.linalg.eigh(second)
    values, vectors = values[::-1], vectors[:, ::-1].T  # rows, largest moment first
    scale = max(float(values[0]), tol.TINY)
    equal = [abs(values[i] - values[i + 1]) <= _DEGENERATE * scale for i in range(2)]
    if equal[0] and equal[1]:
        first = _farthest(v, None)
        second_axis = _farthest(v, first)
        axes = np.array([first, second_axis, np.cross(first, second_axis)])
    elif equal[0] or equal[1]:
        lone = 2 if equal[0] else 0
        axis = vectors[lone] * (-1.0 if _skew(v, areas, vectors[lone : lone + 1])[0] < 0 else 1.0)
        across = _farthest(v, axis)
        axes = np.array([axis, across, np.cross(axis, across)])
        if lone == 2:
            axes = np.array([across, np.cross(axis, across), axis])
    else:
        axes = _signed_axes(vectors, v, areas)
    bounds = np.einsum("ij,kj->ik", v.reshape(-1, 3), axes)
    diagonal = float(np.linalg.norm(bounds.max(axis=0) - bounds.min(axis=0)))
    return SurfaceFrame(axes, centre, diagonal)


def _signed_axes(vectors: np.ndarray, v: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """The three principal axes (rows), the two most skewed signed by their skew, the third completing
    a right-handed frame (so a direction the surface is symmetric along is never signed by noise)."""
    skews = _skew(v, areas, vectors)
    axes = vectors * np.where(skews < 0, -1.0, 1.0)[:, None]
    least = int(np.argmin(np.abs(skews)))
    axes[least] = np.cross(axes[(least + 1) % 3], axes[(least + 2) % 3])
    return axes


def surface_sample(mesh: trimesh.Trimesh, n: int, frame: SurfaceFrame | None = None) -> np.ndarray:
    """(m, 3) float about n points on the surface, in the world frame, in an order set by the surface.

    The points are where the lines of a square grid in the surface frame, along each of its three
    axes, cross the surface; the grid step is chosen so that about n crossings are expected. A surface
    thinner than the step across two axes at once (a wire) may be crossed by few lines.
    """
    triangles = _triangles(mesh)
    frame = frame or frame_of(triangles)
    return frame.to_world(local_sample(triangles, n, frame))


def local_sample(triangles: np.ndarray, n: int, frame: SurfaceFrame) -> np.ndarray:
    """(m, 3) float the points surface_sample gives on the (f, 3, 3) float triangles, in the surface
    frame (surface_sample is frame.to_world of them), sorted by position."""
    local = frame.to_local(triangles.reshape(-1, 3)).reshape(-1, 3, 3)
    crosses = np.cross(local[:, 1] - local[:, 0], local[:, 2] - local[:, 0])
    # A family of lines of step h along axis k crosses a unit of surface |n_k| / h^2 times.
    crossed = float(np.abs(crosses).sum()) / 2
    if n <= 0 or crossed <= 0:
        return np.zeros((0, 3))
    return _local_crossings(local, float(np.sqrt(crossed / n)))


def _local_crossings(triangles: np.ndarray, step: float) -> np.ndarray:
    """(m, 3) float the crossings of the (f, 3, 3) float triangles (surface frame) with the grid lines."""
    counts = _count_crossings(triangles, step)
    cells, along = _crossings(triangles, step, np.concatenate(([0], np.cumsum(counts))))
    # A line through an edge or a corner crosses every triangle there: one crossing met twice or more.
    order = np.lexsort((along, cells[:, 2], cells[:, 1], cells[:, 0]))
    cells, along = cells[order], along[order]
    repeat = np.zeros(len(along), dtype=bool)
    repeat[1:] = np.all(cells[1:] == cells[:-1], axis=1) & (np.diff(along) <= 1e-6 * step)
    cells, along = cells[~repeat], along[~repeat]
    points = np.empty((len(along), 3))
    for k in range(3):
        a, b = _ACROSS[k]
        rows = cells[:, 0] == k
        points[rows, k] = along[rows]
        points[rows, a] = (cells[rows, 1] + 0.5) * step
        points[rows, b] = (cells[rows, 2] + 0.5) * step
    # Ordered by position, so that the sample's order, like the sample, is the surface's.
    keys = np.round(points / (1e-6 * step))
    return points[np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0]))]


_ACROSS = ((1, 2), (0, 2), (0, 1))
_INSIDE = 1e-9  # barycentric slack: a line through an edge is counted by both triangles, then merged


@njit(cache=True, nogil=True)
def _cell_range(lo: float, hi: float, step: float) -> tuple[int, int]:
    """First and last i with (i + 1/2) step in [lo, hi]."""
    return int(np.ceil(lo / step - 0.5)), int(np.floor(hi / step - 0.5))


@njit(cache=True, nogil=True)
def _visit(tri: np.ndarray, k: int, step: float, cells: np.ndarray, along: np.ndarray, at: int) -> int:
    """Crossings of triangle tri (3, 3) with the lines along axis k: written from row at (when cells
    has rows), and how many."""
    a, b = (1, 2) if k == 0 else ((0, 2) if k == 1 else (0, 1))
    ax, ay = tri[0, a], tri[0, b]
    ex1, ey1 = tri[1, a] - ax, tri[1, b] - ay
    ex2, ey2 = tri[2, a] - ax, tri[2, b] - ay
    det = ex1 * ey2 - ey1 * ex2
    scale = abs(ex1) + abs(ey1) + abs(ex2) + abs(ey2)
    if abs(det) <= 1e-12 * scale * scale:
        return 0
    i0, i1 = _cell_range(min(tri[0, a], tri[1, a], tri[2, a]), max(tri[0, a], tri[1, a], tri[2, a]), step)
    j0, j1 = _cell_range(min(tri[0, b], tri[1, b], tri[2, b]), max(tri[0, b], tri[1, b], tri[2, b]), step)
    found = 0
    for i in range(i0 - 1, i1 + 2):
        qx = (i + 0.5) * step - ax
        for j in range(j0 - 1, j1 + 2):
            qy = (j + 0.5) * step - ay
            w1 = (qx * ey2 - qy * ex2) / det
            w2 = (ex1 * qy - ey1 * qx) / det
            w0 = 1.0 - w1 - w2
            if w0 >= -_INSIDE and w1 >= -_INSIDE and w2 >= -_INSIDE:
                if cells.shape[0] > 0:
                    cells[at + found, 0], cells[at + found, 1], cells[at + found, 2] = k, i, j
                    along[at + found] = w0 * tri[0, k] + w1 * tri[1, k] + w2 * tri[2, k]
                found += 1
    return found


@njit(cache=True, nogil=True)
def _count_crossings(triangles: np.ndarray, step: float) -> np.ndarray:
    """(f,) int crossings of each triangle with the three families of lines."""
    counts = np.zeros(len(triangles), dtype=np.int64)
    none_cells = np.zeros((0, 3), dtype=np.int64)
    none_along = np.zeros(0)
    for f in range(len(triangles)):
        for k in range(3):
            counts[f] += _visit(triangles[f], k, step, none_cells, none_along, 0)
    return counts


@njit(cache=True, nogil=True)
def _crossings(triangles: np.ndarray, step: float, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(c, 3) int (axis, i, j) line of each crossing and (c,) float its position along the line."""
    cells = np.zeros((starts[-1], 3), dtype=np.int64)
    along = np.zeros(starts[-1])
    for f in range(len(triangles)):
        at = starts[f]
        for k in range(3):
            at += _visit(triangles[f], k, step, cells, along, at)
    return cells, along
