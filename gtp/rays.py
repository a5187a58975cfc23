"""Ray casting on triangle meshes through Embree (embreex), and area-weighted surface sampling."""

from __future__ import annotations

import math

import numpy as np

try:
    import embreex  # noqa: F401  (imported for its side effect: trimesh's Embree intersector needs it)
except ImportError as exc:  # pragma: no cover - exercised only on a broken install
    raise ImportError(
        "gtp needs embreex for ray casting (pip install embreex); it does not fall back to the slow "
        "pure-Python intersector"
    ) from exc

import trimesh
from numba import njit
from trimesh import util
from trimesh.ray.ray_pyembree import RayMeshIntersector

from gtp import tol
from gtp.ties import HitTies, plane_distance

_TOL_ZERO = util.TOL_ZERO


class RayCaster:
    """First-hit ray queries on one mesh; build once per mesh and reuse.

    mesh : trimesh.Trimesh with outward face normals
    """

    def __init__(self, mesh: trimesh.Trimesh):
        self.mesh = mesh
        self.scale = float(np.linalg.norm(mesh.extents)) or 1.0
        self.offset = tol.RAY_OFFSET * self.scale
        self._intersector = RayMeshIntersector(mesh)
        self.face_normals = np.asarray(mesh.face_normals, dtype=np.float64)
        # The first-hit path calls trimesh's Embree scene and plane-line step directly: the same
        # computation as RayMeshIntersector.intersects_id(multiple_hits=False), without its per-call
        # cache checks (a mesh hash per call), which cost more than the rays themselves on small batches.
        self._scene = self._intersector._scene
        self._plane_origins = np.array(mesh.triangles[:, 0, :], dtype=np.float64)
        # Hits on an edge or on a wall the mesh holds twice are settled in float64 (gtp.ties), not by
        # Embree's float32 traversal, which differs between CPUs there.
        self.ties = HitTies(mesh.triangles, mesh.faces, self.face_normals, self.scale)

    def first_hits(
        self, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of each ray: (m,) bool hit, (m, 3) float locations (NaN if none), (m,) int face (-1).

        origins    : (m, 3) float
        directions : (m, 3) float, unit
        """
        origins = np.ascontiguousarray(origins, dtype=np.float64)
        directions = np.asanyarray(directions, dtype=np.float64)
        m = len(origins)
        hit, locations, faces = _no_hits(m)
        if m == 0:
            return hit, locations, faces
        directions = _unitize(np.ascontiguousarray(directions))
        query = self._scene.run(origins, directions)
        _locate(
            np.asarray(query, dtype=np.int64), self._plane_origins, self.face_normals,
            origins, directions, hit, locations, faces,
        )  # fmt: skip
        self.ties.settle(origins, directions, locations, faces)
        return hit, locations, faces

    def first_hits_of(
        self, rows: np.ndarray, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """first_hits of the rays where the (m,) bool rows is True, no hit (NaN, -1) elsewhere."""
        rows = np.asarray(rows, dtype=bool)
        if rows.all():
            return self.first_hits(origins, directions)
        hit, locations, faces = _no_hits(len(rows))
        hit[rows], locations[rows], faces[rows] = self.first_hits(origins[rows], directions[rows])
        return hit, locations, faces

    def all_hits(
        self, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every hit of every ray: (h,) int ray index, (h, 3) float locations, (h,) int face."""
        origins = np.asanyarray(origins, dtype=np.float64)
        directions = np.asanyarray(directions, dtype=np.float64)
        if len(origins) == 0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        index_tri, index_ray, where = self._intersector.intersects_id(
            origins, directions, multiple_hits=True, return_locations=True
        )
        return np.asarray(index_ray, dtype=np.int64), np.asarray(where), np.asarray(index_tri, dtype=np.int64)


# trimesh's unitize and planes_lines, compiled, operation for operation in the same order, so the same
# bits (tests/gtp/test_rays.py compares them): each row's dot product of three terms summed left to right,
# as numpy's dot with a vector of ones sums them; no fused multiply-adds (numba contracts none).


@njit(cache=True, nogil=True)
def _unitize(vectors: np.ndarray) -> np.ndarray:
    """(m, 3) float rows scaled to unit length (rows of length TOL_ZERO or less kept as they are)."""
    out = np.empty_like(vectors)
    for i in range(len(vectors)):
        x, y, z = vectors[i, 0], vectors[i, 1], vectors[i, 2]
        norm = math.sqrt(x * x + y * y + z * z)
        scale = 1.0 / norm if norm > _TOL_ZERO else norm
        out[i, 0], out[i, 1], out[i, 2] = x * scale, y * scale, z * scale
    return out


@njit(cache=True, nogil=True)
def _locate(
    query: np.ndarray,
    plane_origins: np.ndarray,
    normals: np.ndarray,
    origins: np.ndarray,
    directions: np.ndarray,
    hit: np.ndarray,
    locations: np.ndarray,
    faces: np.ndarray,
) -> None:
    """Where each ray meets the plane of the face Embree reported (query: face or -1), written into hit,
    locations and faces for the rays that meet it."""
    for i in range(len(query)):
        t = query[i]
        if t == -1:
            continue
        meets, distance = plane_distance(origins[i], directions[i], plane_origins[t], normals[t])
        if not meets:
            continue
        for k in range(3):
            locations[i, k] = directions[i, k] * distance + origins[i, k]
        hit[i] = True
        faces[i] = t


def _no_hits(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(m,) False hits, (m, 3) NaN locations and (m,) -1 faces: what a ray that meets nothing reports."""
    return np.zeros(m, dtype=bool), np.full((m, 3), np.nan), np.full(m, -1, dtype=np.int64)


def sample_surface(
    mesh: trimesh.Trimesh, n: int, rng: np.random.Generator, faces: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) float points uniform by area on the surface and (n,) int their faces.

    faces : optional (f_s,) int subset of faces to sample from
    """
    candidates = np.arange(len(mesh.faces)) if faces is None else np.asarray(faces, dtype=np.int64)
    areas = np.asarray(mesh.area_faces)[candidates]
    return _draw(np.asarray(mesh.triangles), candidates, areas, n, rng)


def sample_arrays(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) float the points sample_surface(Trimesh(vertices, faces, process=False), n, rng) gives, bit
    for bit, without building a Trimesh (its cached properties cost more than the sample)."""
    triangles = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    return _draw(triangles, np.arange(len(triangles)), triangle_areas(triangles), n, rng)[0]


def triangle_areas(triangles: np.ndarray) -> np.ndarray:
    """(f,) float area of each of the (f, 3, 3) triangles: the same operations, so the same bits, as
    trimesh's Trimesh.area_faces."""
    edges = triangles[:, 1:, :] - triangles[:, :2, :]
    crosses = np.cross(edges[:, 0], edges[:, 1])
    return np.sqrt((crosses**2).sum(axis=1)) / 2.0


def _draw(
    triangles: np.ndarray, candidates: np.ndarray, areas: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """n points on the (f, 3, 3) triangles, among the candidate faces, by area; and their faces."""
    total = areas.sum()
    if n <= 0 or len(candidates) == 0 or total <= 0:
        return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
    cumulative = np.cumsum(areas)
    chosen = candidates[np.minimum(np.searchsorted(cumulative, rng.random(n) * total), len(candidates) - 1)]
    bary = rng.random((n, 2))
    flip = bary.sum(axis=1) > 1.0
    bary[flip] = 1.0 - bary[flip]
    tri = triangles[chosen]  # (n, 3, 3)
    points = tri[:, 0] + bary[:, :1] * (tri[:, 1] - tri[:, 0]) + bary[:, 1:] * (tri[:, 2] - tri[:, 0])
    return points, chosen


def warm_up() -> None:
    """Compile (or load from numba's disk cache) the first-hit steps now rather than in the first cast."""
    hit, locations, faces = _no_hits(1)
    unit = _unitize(np.ones((1, 3)))
    zeros = np.zeros((1, 3))
    _locate(np.zeros(1, dtype=np.int64), zeros, unit, zeros, unit, hit, locations, faces)
