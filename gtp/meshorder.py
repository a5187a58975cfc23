"""The form a mesh is stored in: vertices on a fine grid, faces and vertices in a canonical order, and
the face traversal that codes that order in under a byte a face.

A kept mesh is most of what a catalog of scans stores (their float32 vertices carry noise in every
bit, and an upload's face order is arbitrary). Before an object is segmented and stored, gtp puts its
cleaned mesh in storage form (`storage_form`):

- every vertex is rounded to a grid of step 2^(floor(log2(diagonal)) - GRID_BITS), about 1e-6 of the
  bounding diagonal (0.24 micrometres on a 25 cm object; a scan's noise is a thousand times larger);
  vertices that meet are merged and faces that collapse are dropped, as cleaning does;
- vertices are first ordered by their grid coordinates and faces by their vertices, so the order no
  longer depends on how the file listed them;
- then faces are renumbered in the order a breadth-first walk across shared edges meets them, each
  turned to start at the edge it was reached through, and vertices in the order faces first name them.

A face list in that order is coded by `traverse`: for each face taken from the walk's queue and each
of its three edges, the faces reached across the edge (a symbol each: 1 when the face brings the next
new vertex, 2 when its third vertex is an earlier one, then an offset), then a 0. `rebuild` reads the
faces back, and both give for every new vertex the face it was reached from, so its grid coordinates
can be predicted by the parallelogram rule (the reached face mirrors the one it came from). Everything
is integer arithmetic; pure numpy and numba.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

# Grid step = 2^(floor(log2(bounding diagonal)) - GRID_BITS): between 2^-21 and 2^-20 of the diagonal.
GRID_BITS = 20
# Traversal symbols.
END, NEW, OLD = 0, 1, 2


@dataclass(frozen=True)
class StorageForm:
    """vertices : (v, 3) float64 on the grid; faces : (f, 3) int64 in canonical order; source : (f,)
    int64 the index of each face among the faces given."""

    vertices: np.ndarray
    faces: np.ndarray
    source: np.ndarray


@dataclass(frozen=True)
class Traversal:
    """The walk of a face list: faces (f, 3) as the walk numbers them, source (f,) the given face of
    each, renumber (v,) the walk's index of each given vertex (-1 when no face names it), the coded
    symbols, offsets and seed codes, and plan (v, 3) for each vertex the (u, w, o) it is predicted from
    (-1 for a vertex a seed face brought)."""

    faces: np.ndarray
    source: np.ndarray
    renumber: np.ndarray
    symbols: np.ndarray
    offsets: np.ndarray
    seeds: np.ndarray
    plan: np.ndarray

    def is_identity(self, faces: np.ndarray, n_vertices: int) -> bool:
        """True when the walk gives back exactly `faces` (so the symbols code them without loss)."""
        return bool(
            np.array_equal(self.faces, faces) and np.array_equal(self.renumber, np.arange(n_vertices))
        )


def grid_step(diagonal: float) -> float:
    """The storage grid's step for a mesh of this bounding diagonal (a power of two)."""
    if not math.isfinite(diagonal) or diagonal <= 0.0:
        raise ValueError(f"a mesh's bounding diagonal must be positive and finite, not {diagonal}")
    return math.ldexp(1.0, math.floor(math.log2(diagonal)) - GRID_BITS)


def storage_form(
    vertices: np.ndarray, faces: np.ndarray, *, kept: Callable[[np.ndarray, np.ndarray], np.ndarray]
) -> StorageForm:
    """The mesh on its grid in canonical order (module docstring).

    kept: (vertices (v, 3) float, faces (f, 3) int) -> (f,) bool the faces to keep of the mesh on the
    grid (cleaning's own test, so a face the rounding flattened or made a repeat is dropped as cleaning
    would drop it).
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    step = grid_step(float(np.linalg.norm(np.ptp(v, axis=0))))
    grid = np.rint(v / step).astype(np.int64)
    # Rows sorted by (x, y, z): the merge and the first, order-free numbering in one call.
    points, inverse = np.unique(grid, axis=0, return_inverse=True)
    f = inverse.reshape(-1)[f]
    source = np.flatnonzero(kept(points * step, f))
    f, source = _sorted_faces(f[source], source)
    walk = traverse(f, len(points))
    order = np.argsort(walk.renumber[walk.renumber >= 0])
    used = np.flatnonzero(walk.renumber >= 0)[order]
    # + 0.0: a coordinate rounded to -0.0 is stored as 0.0.
    return StorageForm(vertices=points[used] * step + 0.0, faces=walk.faces, source=source[walk.source])


def _sorted_faces(f: np.ndarray, source: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces turned to start at their lowest vertex (winding kept) and sorted, with their sources."""
    start = np.argmin(f, axis=1)
    rows = np.arange(len(f))
    turned = np.stack([f[rows, (start + k) % 3] for k in range(3)], axis=1)
    order = np.lexsort((turned[:, 2], turned[:, 1], turned[:, 0]))
    return np.ascontiguousarray(turned[order]), source[order]


def traverse(faces: np.ndarray, n_vertices: int) -> Traversal:
    """The breadth-first walk of `faces` across shared edges (module docstring)."""
    f = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) and (f.min() < 0 or f.max() >= n_vertices):
        raise ValueError("faces name vertices that do not exist")
    out = _walk(f, int(n_vertices))
    return Traversal(*out)


def rebuild(
    symbols: np.ndarray, offsets: np.ndarray, seeds: np.ndarray, n_faces: int, n_vertices: int
) -> tuple[np.ndarray, np.ndarray]:
    """(faces (f, 3), plan (v, 3)) from a walk's codes; ValueError when they do not make such a mesh."""
    faces, plan, status = _rebuild(
        np.ascontiguousarray(symbols, dtype=np.uint8),
        np.ascontiguousarray(offsets, dtype=np.int64),
        np.ascontiguousarray(seeds, dtype=np.int64),
        int(n_faces),
        int(n_vertices),
    )
    if status != 0:
        raise ValueError(f"the face codes do not describe {n_faces} faces on {n_vertices} vertices")
    return faces, plan


def residuals(grid: np.ndarray, plan: np.ndarray) -> np.ndarray:
    """(v, 3) int64: each vertex's grid coordinates minus their prediction from earlier vertices."""
    return _residuals(np.ascontiguousarray(grid, dtype=np.int64), np.ascontiguousarray(plan))


def predicted(res: np.ndarray, plan: np.ndarray) -> np.ndarray:
    """(v, 3) int64 grid coordinates from their residuals (the inverse of `residuals`)."""
    return _predicted(np.ascontiguousarray(res, dtype=np.int64), np.ascontiguousarray(plan))


@njit(cache=True)
def _walk(faces, n_vertices):  # type: ignore[no-untyped-def]
    n = faces.shape[0]
    keys = np.empty(3 * n, dtype=np.int64)
    for i in range(n):
        for k in range(3):
            keys[3 * i + k] = faces[i, k] * n_vertices + faces[i, (k + 1) % 3]
    by_key = np.argsort(keys, kind="mergesort")
    sorted_keys = keys[by_key]
    emitted = np.zeros(n, dtype=np.bool_)
    renumber = -np.ones(n_vertices, dtype=np.int64)
    turned = np.empty((n, 3), dtype=np.int64)  # given vertex ids, each face turned as walked
    out = np.empty((n, 3), dtype=np.int64)
    source = np.empty(n, dtype=np.int64)
    symbols = np.empty(4 * n, dtype=np.uint8)
    offsets = np.empty(n, dtype=np.int64)
    seeds = np.empty(3 * n, dtype=np.int64)
    plan = -np.ones((n_vertices, 3), dtype=np.int64)
    n_out = n_sym = n_off = n_seed = count = head = next_seed = 0
    while n_out < n:
        while emitted[next_seed]:
            next_seed += 1
        s = next_seed
        emitted[s] = True
        for k in range(3):
            x = faces[s, k]
            if renumber[x] < 0:
                renumber[x] = count
                count += 1
                seeds[n_seed] = 0
            else:
                seeds[n_seed] = count - renumber[x]
            n_seed += 1
            turned[n_out, k] = x
            out[n_out, k] = renumber[x]
        source[n_out] = s
        n_out += 1
        while head < n_out:
            for k in range(3):
                u, w, o = turned[head, k], turned[head, (k + 1) % 3], turned[head, (k + 2) % 3]
                key = w * n_vertices + u
                at = np.searchsorted(sorted_keys, key)
                while at < 3 * n and sorted_keys[at] == key:
                    half = by_key[at]
                    at += 1
                    j = half // 3
                    if emitted[j]:
                        continue
                    emitted[j] = True
                    x = faces[j, (half % 3 + 2) % 3]
                    if renumber[x] < 0:
                        renumber[x] = count
                        count += 1
                        symbols[n_sym] = 1
                        plan[renumber[x], 0] = renumber[u]
                        plan[renumber[x], 1] = renumber[w]
                        plan[renumber[x], 2] = renumber[o]
                    else:
                        symbols[n_sym] = 2
                        offsets[n_off] = max(renumber[u], renumber[w]) - renumber[x]
                        n_off += 1
                    n_sym += 1
                    turned[n_out, 0], turned[n_out, 1], turned[n_out, 2] = w, u, x
                    out[n_out, 0], out[n_out, 1], out[n_out, 2] = renumber[w], renumber[u], renumber[x]
                    source[n_out] = j
                    n_out += 1
                symbols[n_sym] = 0
                n_sym += 1
            head += 1
    return out, source, renumber, symbols[:n_sym], offsets[:n_off], seeds[:n_seed], plan


@njit(cache=True)
def _rebuild(symbols, offsets, seeds, n, n_vertices):  # type: ignore[no-untyped-def]
    out = np.zeros((n, 3), dtype=np.int64)
    plan = -np.ones((n_vertices, 3), dtype=np.int64)
    n_out = p = q = r = count = head = 0
    while n_out < n:
        if head == n_out:
            for k in range(3):
                if r >= len(seeds):
                    return out, plan, 1
                code = seeds[r]
                r += 1
                if code == 0:
                    x = count
                    count += 1
                else:
                    x = count - code
                if x < 0 or x >= n_vertices:
                    return out, plan, 1
                out[n_out, k] = x
            n_out += 1
        for k in range(3):
            u, w, o = out[head, k], out[head, (k + 1) % 3], out[head, (k + 2) % 3]
            while True:
                if p >= len(symbols):
                    return out, plan, 1
                s = symbols[p]
                p += 1
                if s == 0:
                    break
                if n_out >= n:
                    return out, plan, 1
                if s == 1:
                    x = count
                    count += 1
                    if x >= n_vertices:
                        return out, plan, 1
                    plan[x, 0], plan[x, 1], plan[x, 2] = u, w, o
                elif s == 2 and q < len(offsets):
                    x = max(u, w) - offsets[q]
                    q += 1
                    if x < 0 or x >= count:
                        return out, plan, 1
                else:
                    return out, plan, 1
                out[n_out, 0], out[n_out, 1], out[n_out, 2] = w, u, x
                n_out += 1
        head += 1
    if count != n_vertices:
        return out, plan, 1
    return out, plan, 0


@njit(cache=True)
def _residuals(grid, plan):  # type: ignore[no-untyped-def]
    out = np.empty_like(grid)
    for i in range(grid.shape[0]):
        for c in range(3):
            out[i, c] = grid[i, c] - _prediction(grid, plan, i, c)
    return out


@njit(cache=True)
def _predicted(res, plan):  # type: ignore[no-untyped-def]
    grid = np.empty_like(res)
    for i in range(res.shape[0]):
        for c in range(3):
            grid[i, c] = res[i, c] + _prediction(grid, plan, i, c)
    return grid


@njit(cache=True)
def _prediction(grid, plan, i, c):  # type: ignore[no-untyped-def]
    u, w, o = plan[i, 0], plan[i, 1], plan[i, 2]
    if u >= 0:
        return grid[u, c] + grid[w, c] - grid[o, c]
    return grid[i - 1, c] if i > 0 else 0


def warm_up() -> None:
    """Compile (or load from numba's disk cache) the walk, its inverse and the vertex prediction."""
    faces = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    walk = traverse(faces, 4)
    rebuild(walk.symbols, walk.offsets, walk.seeds, 2, 4)
    grid = np.arange(12, dtype=np.int64).reshape(4, 3)
    predicted(residuals(grid, walk.plan), walk.plan)
