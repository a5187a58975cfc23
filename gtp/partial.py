"""One depth view of an object standing on a support: the object's points, its parts, its completion.

The steps, in order (PartialView holds what each gives):

1. Checks: a cloud that is empty, holds NaN/Inf, spans more than `max_extent` (it looks like
   millimetres) or more than `max_points` points is refused with CloudError.
2. Support plane: the user's, or the dominant plane of the cloud found by RANSAC (a fixed seed, so the
   same cloud gives the same plane), refined by least squares on its inliers, its normal turned to the
   viewpoint's side.
3. Object: the points more than `above` over the plane, thinned on a voxel grid and joined into
   clusters of points closer than `cluster_gap`. The largest cluster is the object; the other clusters
   (other objects, clutter) are obstacles: they are kept in the collision points, so the hand stays
   clear of them, but nothing is planned on them.
4. Observed surface: the object's points binned into a range image seen from the viewpoint (about
   `voxel` per pixel, the mean of the nearest layer in each pixel) and triangulated between neighbouring
   pixels whose depths agree; normals face the viewpoint. The same image of every observed point (table
   and obstacles too) records where the camera saw free space.
5. Completion: the object's points (with `mirror`, also their mirror image about the vertical plane,
   orthogonal to the view, that contradicts the observation least: Bohg et al., "Mind the gap", 2011)
   are cut into superquadric parts by split-and-merge (gtp.segmentation.segment_points), each part's
   superquadric grown until it holds `enclose` of its points. Each part's surface, less
   what lies inside another part, in space the camera saw to be free, on the observed surface or under
   the plane, stands in for the unseen side.
6. Planning (plan_partial_grasps): the planning mesh is the observed surface (its faces first) plus the
   completion; jaw 1 is drawn on the observed surface, and the hand's sweep is checked against every
   observed point above the plane, samples of the completion and the support plane.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from gtp import tol
from gtp.budget import check_budget
from gtp.grasps import DEFAULT_MU, Grasps, sample_grasp_candidates
from gtp.gripper import Gripper, get_gripper
from gtp.pointfile import CloudError
from gtp.poses import CollisionChecker
from gtp.rays import RayCaster
from gtp.robot_grasps import MAX_ROUND, RobotGrasps, RobotPlanResult, pose_contacts
from gtp.robust import RobustModel, robust_quality
from gtp.segmentation import SegmentParams, segment_points
from gtp.superquadric import Superquadric
from gtp.sweep import ObjectSweep


@dataclass(frozen=True)
class PartialParams:
    """Settings of the partial-view pipeline (metres unless said).

    max_points      : most points a cloud may hold
    max_extent      : a cloud wider than this looks like millimetres and is refused
    plane_threshold : RANSAC inlier distance to the plane
    plane_iterations, plane_sample : RANSAC hypotheses, and points each is scored on
    above           : object points lie at least this far over the plane
    voxel           : grid the object is thinned to (and the range image's pixel footprint)
    cluster_gap     : points closer than this belong to one cluster
    min_object      : fewest thinned points an object may have
    normals_k       : neighbours a point normal is estimated from
    depth_jump      : neighbouring pixels are joined when their depths differ by less than this many
                      pixel footprints (and at least `depth_floor`)
    carve_margin    : completion surface within this of seen free space or of the observed surface is cut
    mirror          : complete by the mirror image before fitting the parts (off: on the tuning set it
                      made the completion larger than the object and cut the grasps found by half or more)
    enclose         : each part's superquadric is grown until it holds this share of its points
    segment_points  : points the parts are cut from (a seeded subsample)
    sq_resolution   : superquadric surface mesh resolution
    seed            : the RANSAC and subsample stream
    """

    max_points: int = 2_000_000
    max_extent: float = 20.0
    plane_threshold: float = 0.004
    plane_iterations: int = 200
    plane_sample: int = 8000
    above: float = 0.006
    voxel: float = 0.002
    cluster_gap: float = 0.01
    min_object: int = 30
    normals_k: int = 12
    depth_jump: float = 4.0
    depth_floor: float = 0.005
    carve_margin: float = 0.003
    mirror: bool = False
    enclose: float = 0.95
    segment_points: int = 900
    sq_resolution: int = 24
    segment: SegmentParams = field(default_factory=lambda: SegmentParams(max_depth=3, levels=2))
    seed: int = 0


@dataclass(frozen=True)
class PartialView:
    """The object seen in one view, with its completion.

    points          : (n, 3) every observed point, as given
    plane           : (4,) unit [a, b, c, d], (a, b, c) toward the object
    object_points   : (m, 3) the object's points (range-image pixels, one per pixel)
    object_normals  : (m, 3) their normals, facing the viewpoint
    obstacle_points : (o, 3) points over the plane that belong to other clusters
    viewpoint       : (3,) the camera position
    parts           : the completed parts' superquadrics
    part_labels     : (m,) int the part each object point was cut into
    mesh            : the planning mesh: observed surface, faces [0, n_observed), then the completion
    n_observed      : how many of mesh's faces are observed surface
    clusters        : how many clusters stood over the plane
    mirrored        : whether the completion used a mirror image
    raw_object_points : (r, 3) the object cluster's points as given (before the range image)
    timing_ms       : per step
    """

    points: np.ndarray
    plane: np.ndarray
    object_points: np.ndarray
    object_normals: np.ndarray
    obstacle_points: np.ndarray
    viewpoint: np.ndarray
    parts: tuple[Superquadric, ...]
    part_labels: np.ndarray
    mesh: trimesh.Trimesh
    n_observed: int
    clusters: int
    mirrored: bool
    raw_object_points: np.ndarray
    timing_ms: dict[str, float]


# ---- checks -----------------------------------------------------------------------------------------
def check_cloud(points: np.ndarray, params: PartialParams | None = None) -> np.ndarray:
    """The (n, 3) float64 points, or CloudError saying what is wrong with them."""
    params = params or PartialParams()
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudError(f"a cloud is (N, 3) points, not an array of shape {points.shape}")
    if len(points) == 0:
        raise CloudError("the cloud is empty: it holds no points")
    if len(points) > params.max_points:
        raise CloudError(
            f"the cloud holds {len(points)} points, over the limit of {params.max_points}; thin it first"
        )
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise CloudError(
            f"{int(bad.sum())} of the cloud's {len(points)} points are NaN or Inf (first at index "
            f"{int(np.flatnonzero(bad)[0])}); drop them before sending"
        )
    extent = float(np.ptp(points, axis=0).max())
    if extent > params.max_extent:
        raise CloudError(
            f"the cloud spans {extent:.1f} units: that looks like millimetres; send metres "
            "(divide the coordinates by 1000)"
        )
    return points


def check_plane(plane: np.ndarray) -> np.ndarray:
    """A (4,) support plane with a unit normal, or CloudError."""
    plane = np.asarray(plane, dtype=np.float64).reshape(-1)
    if plane.shape != (4,) or not np.all(np.isfinite(plane)):
        raise CloudError("support_plane is [a, b, c, d] with a*x + b*y + c*z + d = 0, four finite numbers")
    norm = float(np.linalg.norm(plane[:3]))
    if norm < 1e-9:
        raise CloudError("support_plane needs a nonzero normal (a, b, c)")
    return plane / norm


# ---- support plane ----------------------------------------------------------------------------------
def fit_support_plane(
    points: np.ndarray, viewpoint: np.ndarray, params: PartialParams | None = None
) -> np.ndarray:
    """(4,) unit plane of the cloud's dominant flat region, normal toward the viewpoint (RANSAC, seeded)."""
    params = params or PartialParams()
    rng = np.random.default_rng(params.seed)
    n = len(points)
    if n < 3:
        raise CloudError("the cloud has fewer than 3 points: no support plane can be found")
    sample = points[np.sort(rng.choice(n, min(n, params.plane_sample), replace=False))]
    triples = sample[rng.integers(0, len(sample), size=(params.plane_iterations, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1)
    ok = length > 1e-12
    normals = normals[ok] / length[ok, None]
    if len(normals) == 0:
        raise CloudError("the cloud's points are all on a line: no support plane can be found")
    offsets = -np.einsum("ij,ij->i", normals, triples[ok, 0])
    counts = np.zeros(len(normals), dtype=np.int64)
    for chunk in np.array_split(np.arange(len(normals)), max(1, len(normals) // 50)):
        distance = np.abs(sample @ normals[chunk].T + offsets[chunk])
        counts[chunk] = (distance < params.plane_threshold).sum(axis=0)
    best = int(np.argmax(counts))
    plane = np.append(normals[best], offsets[best])
    # refine by least squares on the inliers of a larger sample, twice (the second on the first's inliers)
    refine = points if n <= 8 * params.plane_sample else points[:: n // (8 * params.plane_sample)]
    for _ in range(2):
        inliers = refine[np.abs(refine @ plane[:3] + plane[3]) < params.plane_threshold]
        if len(inliers) < 3:
            break
        centre = inliers.mean(axis=0)
        _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
        normal = vt[2]
        plane = np.append(normal, -normal @ centre)
    if plane[:3] @ viewpoint + plane[3] < 0:
        plane = -plane
    return plane


# ---- object and obstacles ---------------------------------------------------------------------------
def _thin(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """(v, 3) voxel means of the points and (n,) int the voxel of each point."""
    cells = np.floor(points / voxel).astype(np.int64)
    _, inverse = np.unique(cells, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse).astype(np.float64)
    means = np.stack([np.bincount(inverse, weights=points[:, i]) for i in range(3)], axis=1) / counts[:, None]
    return means, inverse


def _clusters(points: np.ndarray, gap: float) -> np.ndarray:
    """(n,) int cluster label of each point, clusters numbered largest first."""
    pairs = cKDTree(points).query_pairs(gap, output_type="ndarray")
    n = len(points)
    graph = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    order = np.lexsort((np.arange(len(sizes)), -sizes))  # largest first, ties by first point
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rank[labels]


def point_normals(points: np.ndarray, viewpoint: np.ndarray, k: int = 12) -> np.ndarray:
    """(n, 3) unit normals of the points (the least-spread direction of k neighbours), facing the
    viewpoint."""
    k = min(k, len(points))
    _, idx = cKDTree(points).query(points, k=k)
    neighbours = points[idx.reshape(len(points), -1)]
    centred = neighbours - neighbours.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
    normals = vectors[:, :, 0]
    flip = np.einsum("ij,ij->i", normals, viewpoint - points) < 0
    normals[flip] *= -1
    return normals


# ---- range image --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _RangeImage:
    """A virtual pinhole camera at the viewpoint: basis (3, 3) rows x, y, z (z toward the object)."""

    viewpoint: np.ndarray
    basis: np.ndarray
    pitch: float  # pixel size in tangent-plane units (footprint / depth)
    origin: np.ndarray  # (2,) tangent-plane coordinates of pixel (0, 0)
    shape: tuple[int, int]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n,) int rows, (n,) int cols (-1 outside) and (n,) float depth along z of world points."""
        local = (points - self.viewpoint) @ self.basis.T
        depth = local[:, 2]
        safe = np.where(depth > 1e-9, depth, np.nan)
        u = (local[:, 0] / safe - self.origin[0]) / self.pitch
        v = (local[:, 1] / safe - self.origin[1]) / self.pitch
        col = np.floor(np.nan_to_num(u, nan=-1.0)).astype(np.int64)
        row = np.floor(np.nan_to_num(v, nan=-1.0)).astype(np.int64)
        inside = (depth > 1e-9) & (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])
        return np.where(inside, row, -1), np.where(inside, col, -1), depth

    def nearest_depth(self, points: np.ndarray) -> np.ndarray:
        """(h, w) float depth of the nearest of the points in each pixel (inf where none)."""
        row, col, depth = self.project(points)
        image = np.full(self.shape[0] * self.shape[1], np.inf)
        ok = row >= 0
        np.minimum.at(image, row[ok] * self.shape[1] + col[ok], depth[ok])
        return image.reshape(self.shape)


def _range_image(points: np.ndarray, viewpoint: np.ndarray, voxel: float, grow: float) -> _RangeImage:
    centre = points.mean(axis=0)
    z = centre - viewpoint
    distance = float(np.linalg.norm(z))
    if distance < 1e-9:
        raise CloudError("the viewpoint lies at the object's centre: give the camera position as viewpoint")
    z /= distance
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    basis = np.stack((x, y, z))
    local = (points - viewpoint) @ basis.T
    if (local[:, 2] <= 1e-6).any():
        raise CloudError("some object points are behind the viewpoint: check the viewpoint")
    tangent = local[:, :2] / local[:, 2:3]
    pitch = voxel / float(np.median(local[:, 2]))
    lo, hi = tangent.min(axis=0), tangent.max(axis=0)
    span = hi - lo
    lo, hi = lo - grow * span - 2 * pitch, hi + grow * span + 2 * pitch
    shape = tuple(int(s) for s in np.ceil((hi - lo) / pitch)[::-1])
    return _RangeImage(viewpoint, basis, pitch, lo, (shape[0], shape[1]))


def _pixel_points(image: _RangeImage, points: np.ndarray, layer: float) -> tuple[np.ndarray, np.ndarray]:
    """(h, w, 3) the mean of each pixel's nearest layer of the points (NaN where none), (h, w) its depth."""
    row, col, depth = image.project(points)
    ok = row >= 0
    flat = row[ok] * image.shape[1] + col[ok]
    p, d = points[ok], depth[ok]
    size = image.shape[0] * image.shape[1]
    nearest = np.full(size, np.inf)
    np.minimum.at(nearest, flat, d)
    near = d <= nearest[flat] + layer
    count = np.bincount(flat[near], minlength=size).astype(np.float64)
    sums = np.stack([np.bincount(flat[near], weights=p[near, i], minlength=size) for i in range(3)], axis=1)
    means = np.where(count[:, None] > 0, sums / np.maximum(count, 1)[:, None], np.nan)
    depth_mean = np.bincount(flat[near], weights=d[near], minlength=size) / np.maximum(count, 1)
    depth_mean = np.where(count > 0, depth_mean, np.nan)
    return means.reshape(*image.shape, 3), depth_mean.reshape(image.shape)


def _grid_faces(
    valid: np.ndarray, depth: np.ndarray, footprint: np.ndarray, params: PartialParams
) -> np.ndarray:
    """(f, 3) int triangles over an (h, w) pixel grid (indices row * w + col) between valid neighbours."""
    h, w = valid.shape
    idx = np.arange(h * w).reshape(h, w)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    flat_valid, flat_depth = valid.reshape(-1), np.nan_to_num(depth.reshape(-1), nan=0.0)
    jump = np.maximum(params.depth_jump * footprint.reshape(-1), params.depth_floor)
    out = []
    for tri in ((a, c, b), (b, c, d)):
        t = np.stack([x.reshape(-1) for x in tri], axis=1)
        ok = flat_valid[t].all(axis=1)
        dd = flat_depth[t]
        ok &= (dd.max(axis=1) - dd.min(axis=1)) < jump[t].min(axis=1)
        out.append(t[ok])
    return np.concatenate(out)


# ---- completion -------------------------------------------------------------------------------------
def _mirror(
    points: np.ndarray, image: _RangeImage, seen: np.ndarray, plane: np.ndarray, margin: float
) -> tuple[np.ndarray | None, float]:
    """The points mirrored about the vertical plane (orthogonal to the horizontal view direction) whose
    mirror image falls least into space the camera saw to be free, and the fraction that did."""
    view = image.basis[2] - (image.basis[2] @ plane[:3]) * plane[:3]
    if np.linalg.norm(view) < 0.3:
        return None, 1.0  # looking straight down: the unseen side is under the object, on the support
    view /= np.linalg.norm(view)
    along = points @ view
    best: tuple[float, float, np.ndarray] | None = None
    for q in np.linspace(0.3, 1.0, 15):
        offset = float(np.quantile(along, q))
        mirrored = points - 2.0 * (along - offset)[:, None] * view
        row, col, depth = image.project(mirrored)
        ok = row >= 0
        known = np.full(len(mirrored), np.inf)
        known[ok] = seen[row[ok], col[ok]]
        violated = (depth < known - margin) | (mirrored @ plane[:3] + plane[3] < -margin)
        # a mirror point off the image lies where the camera saw nothing: counts as a contradiction
        violated |= ~ok
        score = float(violated.mean())
        if best is None or score <= best[0] + 1e-3:
            best = (score, offset, mirrored)
    assert best is not None
    return best[2], best[0]


def superquadric_surface(sq: Superquadric, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """(v, 3) vertices and (f, 3) faces of the superquadric's surface (world frame), every face turned
    outward (a superquadric is star-shaped about its centre) and none degenerate."""
    eta = np.linspace(-np.pi / 2, np.pi / 2, resolution + 1)
    omega = np.linspace(-np.pi, np.pi, 2 * resolution + 1)
    ee, oo = np.meshgrid(eta, omega, indexing="ij")
    local = sq.surface_points_local(ee.ravel(), oo.ravel())
    rows, cols = ee.shape
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.column_stack((a, b, c)), np.column_stack((a, c, d))])
    tri = local[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(normal, axis=1)
    faces = faces[area > 1e-14 * max(float(np.max(sq.scale)) ** 2, 1e-12)]
    tri = local[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", normal, tri.mean(axis=1)) < 0
    faces[inward] = faces[inward][:, ::-1]
    return local @ sq.rotation.T + sq.translation, faces


def _union_surfaces(parts: list[Superquadric], resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of every part's surface less the faces inside another part."""
    vertices, faces = [], []
    base = 0
    for i, sq in enumerate(parts):
        v, f = superquadric_surface(sq, resolution)
        inside = np.zeros(len(v), dtype=bool)
        for j, other in enumerate(parts):
            if j != i:
                inside |= other.inside_outside(v) < 0.98
        keep = ~inside[f].all(axis=1)
        vertices.append(v)
        faces.append(f[keep] + base)
        base += len(v)
    if not vertices:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(vertices), np.concatenate(faces)


def _enclosing(sq: Superquadric, points: np.ndarray, share: float) -> Superquadric:
    """The superquadric grown about its centre until it holds `share` of its points (never shrunk):
    an unseen side too small would let the hand's fingers into the object."""
    if len(points) == 0 or share <= 0:
        return sq
    value = float(np.quantile(sq.inside_outside(points), share))
    grow = value ** (sq.shape[0] / 2) if value > 1 else 1.0
    return Superquadric(sq.shape, sq.scale * grow, sq.rotation, sq.translation)


def _fallback_superquadric(points: np.ndarray) -> Superquadric:
    lo, hi = points.min(axis=0), points.max(axis=0)
    return Superquadric(np.ones(2), np.maximum((hi - lo) / 2, 1e-3), np.eye(3), (hi + lo) / 2)


def observe(
    points: np.ndarray,
    viewpoint: np.ndarray | None = None,
    support_plane: np.ndarray | None = None,
    params: PartialParams | None = None,
) -> PartialView:
    """The PartialView of a cloud (world frame) seen from viewpoint (default the origin)."""
    params = params or PartialParams()
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    points = check_cloud(points, params)
    viewpoint = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(viewpoint)):
        raise CloudError("viewpoint must be three finite numbers [x, y, z]")
    plane = _view_plane(points, viewpoint, support_plane, params)
    t1 = time.perf_counter()
    timing["plane"] = (t1 - t0) * 1e3
    raw_object, obstacles, clusters = _object_cluster(points, plane, params)
    t2 = time.perf_counter()
    timing["object"] = (t2 - t1) * 1e3
    surface = _observed_surface(points, raw_object, viewpoint, params)
    t3 = time.perf_counter()
    timing["surface"] = (t3 - t2) * 1e3
    parts, part_labels, mirrored = _view_parts(surface, plane, params)
    t4 = time.perf_counter()
    timing["parts"] = (t4 - t3) * 1e3
    mesh, n_observed = _completed_mesh(surface, parts, plane, viewpoint, params)
    timing["completion"] = (time.perf_counter() - t4) * 1e3
    return PartialView(
        points=points,
        plane=plane,
        object_points=surface.object_points,
        object_normals=surface.normals,
        obstacle_points=obstacles,
        viewpoint=viewpoint,
        parts=tuple(parts),
        part_labels=part_labels,
        mesh=mesh,
        n_observed=n_observed,
        clusters=clusters,
        mirrored=mirrored is not None,
        raw_object_points=raw_object,
        timing_ms=timing,
    )


def _view_plane(
    points: np.ndarray, viewpoint: np.ndarray, support_plane: np.ndarray | None, params: PartialParams
) -> np.ndarray:
    """The support plane given (checked) or found, with the camera on the object's side of it."""
    if support_plane is not None:
        plane = check_plane(support_plane)
    else:
        plane = fit_support_plane(points, viewpoint, params)
    if plane[:3] @ viewpoint + plane[3] <= 0:
        raise CloudError(
            "the viewpoint is under the support plane: the plane's normal (a, b, c) must point to the "
            "object's side, and the camera must look at the object from that side"
        )
    return plane


def _object_cluster(
    points: np.ndarray, plane: np.ndarray, params: PartialParams
) -> tuple[np.ndarray, np.ndarray, int]:
    """The points of the largest cluster over the plane, the other clusters' points, the cluster count."""
    height = points @ plane[:3] + plane[3]
    over = height > params.above
    if not over.any():
        raise CloudError(
            f"nothing stands on the support plane: no point is more than {params.above * 1000:.0f} mm over it"
        )
    check_budget()
    above = points[over]
    thinned, voxel_of = _thin(above, params.voxel * 1.5)
    labels = _clusters(thinned, params.cluster_gap)
    clusters = int(labels.max()) + 1
    if int((labels == 0).sum()) < params.min_object:
        raise CloudError(
            f"too little stands on the support plane ({int((labels == 0).sum())} thinned points in the "
            "largest cluster): move the camera closer or check the units"
        )
    point_label = labels[voxel_of]
    return above[point_label == 0], above[point_label != 0], clusters


@dataclass(frozen=True)
class _Surface:
    """The object's observed surface: its range image, per pixel depth and validity, what the camera saw
    along each pixel, the surface's points, faces (turned to the camera) and normals."""

    image: _RangeImage
    pixel_depth: np.ndarray
    valid: np.ndarray
    seen: np.ndarray
    object_points: np.ndarray
    faces: np.ndarray
    normals: np.ndarray


def _observed_surface(
    points: np.ndarray, raw_object: np.ndarray, viewpoint: np.ndarray, params: PartialParams
) -> _Surface:
    """The range image of the object (pixels about `voxel` wide at the object's distance) as a surface."""
    image = _range_image(raw_object, viewpoint, params.voxel, grow=1.0)
    pixel_points, pixel_depth = _pixel_points(image, raw_object, params.carve_margin)
    valid = np.isfinite(pixel_depth)
    seen = image.nearest_depth(points)  # what the camera saw along each pixel: free space in front
    footprint = np.where(valid, pixel_depth * image.pitch, np.inf)
    faces = _grid_faces(valid, pixel_depth, footprint, params)
    flat_points = pixel_points.reshape(-1, 3)
    used = np.flatnonzero(valid.reshape(-1))
    remap = np.full(len(flat_points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    object_points = flat_points[used]
    faces = remap[faces]
    normals = point_normals(object_points, viewpoint, params.normals_k)
    tri = object_points[faces]
    face_normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", face_normal, viewpoint - tri.mean(axis=1)) < 0
    faces[flip] = faces[flip][:, ::-1]
    return _Surface(image, pixel_depth, valid, seen, object_points, faces, normals)


def _view_parts(
    surface: _Surface, plane: np.ndarray, params: PartialParams
) -> tuple[list[Superquadric], np.ndarray, np.ndarray | None]:
    """The observed points cut into superquadric parts (each grown to enclose its points), the part of
    every observed point, and the mirrored points when mirroring is on."""
    object_points = surface.object_points
    mirrored = None
    if params.mirror:
        mirrored, _ = _mirror(object_points, surface.image, surface.seen, plane, params.carve_margin)
    cloud = object_points if mirrored is None else np.concatenate((object_points, mirrored))
    rng = np.random.default_rng(params.seed)
    if len(cloud) > params.segment_points:
        pick = np.sort(rng.choice(len(cloud), params.segment_points, replace=False))
    else:
        pick = np.arange(len(cloud))
    centre = cloud.mean(axis=0)
    diag = float(np.linalg.norm(np.ptp(cloud, axis=0)))
    seg_labels, fits, _, _ = segment_points(
        cloud[pick] - centre, params=params.segment, rng=np.random.default_rng(0), diag=diag
    )
    parts: list[Superquadric] = []
    for i, fit in enumerate(fits):
        members = cloud[pick][seg_labels == i]
        if fit.converged and fit.superquadric is not None:
            sq = fit.superquadric
            sq = Superquadric(sq.shape, sq.scale, sq.rotation, sq.translation + centre)
            parts.append(_enclosing(sq, members, params.enclose))
        elif len(members):
            parts.append(_fallback_superquadric(members))
    nearest_part = cKDTree(cloud[pick]).query(object_points)[1]
    return parts, seg_labels[nearest_part], mirrored


def _completed_mesh(
    surface: _Surface,
    parts: list[Superquadric],
    plane: np.ndarray,
    viewpoint: np.ndarray,
    params: PartialParams,
) -> tuple[trimesh.Trimesh, int]:
    """The observed surface plus the parts' surfaces where the camera could not see, and how many of the
    mesh's faces are observed ones (they come first)."""
    image, seen, valid, pixel_depth = surface.image, surface.seen, surface.valid, surface.pixel_depth
    object_points, faces = surface.object_points, surface.faces
    sq_vertices, sq_faces = _union_surfaces(parts, params.sq_resolution)
    row, col, depth = image.project(sq_vertices)
    ok = row >= 0
    keep_vertex = np.ones(len(sq_vertices), dtype=bool)
    seen_at = np.full(len(sq_vertices), np.inf)
    seen_at[ok] = seen[row[ok], col[ok]]
    object_at = np.full(len(sq_vertices), np.nan)
    object_at[ok] = pixel_depth[row[ok], col[ok]]
    keep_vertex &= ~(depth < seen_at - params.carve_margin)  # in space the camera saw to be free
    keep_vertex &= ~(np.nan_to_num(object_at, nan=-np.inf) + params.carve_margin > depth)  # on the surface
    keep_vertex &= sq_vertices @ plane[:3] + plane[3] > 0  # under the support
    sq_faces = sq_faces[keep_vertex[sq_faces].all(axis=1)]
    # a completion face turned to the camera in a pixel where the object was seen would be a second
    # entry into the object behind the observed one: the observed surface stands for it
    tri = sq_vertices[sq_faces]
    centroid = tri.mean(axis=1)
    facing = (
        np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), centroid - viewpoint)
        < 0
    )
    row, col, _ = image.project(centroid)
    on_object = np.zeros(len(centroid), dtype=bool)
    on_object[row >= 0] = valid[row[row >= 0], col[row >= 0]]
    sq_faces = sq_faces[~(facing & on_object)]
    # only the completion's vertices that its kept faces use (ObjectSweep takes every vertex as a point)
    used_sq = np.unique(sq_faces)
    renumber = np.full(len(sq_vertices), -1, dtype=np.int64)
    renumber[used_sq] = np.arange(len(used_sq))
    vertices = np.concatenate((object_points, sq_vertices[used_sq]))
    all_faces = np.concatenate((faces, renumber[sq_faces].reshape(-1, 3) + len(object_points)))
    mesh = trimesh.Trimesh(vertices, all_faces, process=False)
    good = mesh.area_faces > 1e-12
    n_observed = int(good[: len(faces)].sum())
    return trimesh.Trimesh(vertices, all_faces[good], process=False), n_observed


# ---- planning ---------------------------------------------------------------------------------------
# The hand is kept this far over the support plane: where the object's unseen side lies elsewhere than its
# completion, the pads close to another width than planned, and a curling finger (the 2F-85's) moves on
# along the approach as it closes.
PLANE_MARGIN = 0.003
NOISE_MARGIN = 0.0015


def partial_checker(view: PartialView) -> CollisionChecker:
    """The hand's sweep checked against the observed object (its range-image points, the mean of each
    pixel's nearest layer: the raw points' depth noise would stand out of the surface the pads stop
    on), every observed point of the other clusters, samples of the completion and the support plane.

    The observed surface is checked NOISE_MARGIN inside (along its normals) from where it was seen: the
    pads must be clear of the object until a millimetre or two before they stop, and a surface seen
    through depth noise stands that far out of the true one in places."""
    vertices = np.array(view.mesh.vertices, dtype=np.float64)
    m = len(view.object_points)
    vertices[:m] -= NOISE_MARGIN * view.object_normals
    # the other clusters' points ride along as vertices (ObjectSweep keeps every vertex beside its samples)
    carrier = trimesh.Trimesh(
        np.concatenate((vertices, view.obstacle_points)), np.asarray(view.mesh.faces), process=False
    )
    raised = view.plane - np.array([0.0, 0.0, 0.0, PLANE_MARGIN])
    return CollisionChecker(view.mesh, raised, points=ObjectSweep(carrier))


@dataclass(frozen=True)
class PartialPlan:
    """Grasps planned on a partial view: the RobotPlanResult, and (k, 2) bool which contacts lie on
    observed surface."""

    result: RobotPlanResult
    observed_contacts: np.ndarray
    timing_ms: dict[str, float]


# Contact pairs the hand cannot take without crossing the support, screened out before their pose search
# (which would reject them too, at a few milliseconds each). Measured on the full meshes of the tuning set
# on a table (both preset hands): no pair whose lower contact is under 10 mm, 0-19 % of those at 10-20 mm,
# and none of those closing steeper than 0.5 (|cos| to the plane normal) under 50 mm, found a free pose.
LOW_CONTACT = 0.015
STEEP = 0.5
STEEP_CONTACT = 0.08
HEIGHT_STEP = 0.02  # pairs are searched in bands of their lower contact's height, highest band first


def reachable_over(contacts: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """(k,) bool the (k, 2, 3) contact pairs that pass the support screen (see LOW_CONTACT)."""
    height = contacts @ plane[:3] + plane[3]  # (k, 2)
    axis = contacts[:, 1] - contacts[:, 0]
    steep = np.abs(axis @ plane[:3]) > STEEP * np.maximum(np.linalg.norm(axis, axis=1), 1e-12)
    low = height.min(axis=1)
    return (low > LOW_CONTACT) & (~steep | (low > STEEP_CONTACT))


def _joined(items: list[RobotGrasps]) -> RobotGrasps:
    """The robot grasps of every item, in order."""
    items = [g for g in items if len(g)]
    if not items:
        return RobotGrasps(Grasps.empty(), np.zeros((0, 4, 4)), np.zeros(0), np.zeros(0))
    return RobotGrasps(
        Grasps.concatenate([g.grasps for g in items]),
        np.concatenate([g.pose for g in items]),
        np.concatenate([g.clearance for g in items]),
        np.concatenate([g.robust_quality for g in items]),
    )


def jaw_faces(view: PartialView) -> np.ndarray | None:
    """The observed faces jaw 1 is drawn from: those high enough over the support and turned away from
    its normal enough that a pair drawn there can pass the support screen (reachable_over); all observed
    faces when none are, None when there are none."""
    if view.n_observed == 0:
        return None
    observed = np.arange(view.n_observed)
    normals = np.asarray(view.mesh.face_normals)[observed]
    centres = np.asarray(view.mesh.triangles_center)[observed]
    ok = (np.abs(normals @ view.plane[:3]) < STEEP) & (centres @ view.plane[:3] + view.plane[3] > LOW_CONTACT)
    return observed[ok] if ok.any() else observed


def plan_partial_grasps(
    view: PartialView,
    n: int,
    gripper: Gripper | str | None = None,
    mu: float = DEFAULT_MU,
    *,
    rng: np.random.Generator,
    rolls: int = tol.ROLLS,
    max_rounds: int = 6,
    model: RobustModel | None = None,
) -> PartialPlan:
    """Up to n robot grasps on the view's observed surface and completion, best robust quality first.

    As gtp.robot_grasps.plan_robot_grasps, from the same pieces (antipodal candidates, the roll search
    against the sweep, the pads closed and the hand recentred on them, robust quality), with jaw 1
    drawn on the observed surface and pairs with a contact too low over the support screened out
    before their pose search. Robust quality is estimated for the n returned only.
    """
    gripper = get_gripper(gripper)
    t0 = time.perf_counter()
    caster = RayCaster(view.mesh)
    checker = partial_checker(view)
    t1 = time.perf_counter()
    faces = jaw_faces(view)
    stats = dict.fromkeys(
        ("candidates", "antipodal", "low", "checked", "collision_rejected", "jaw_rejected"), 0
    )
    kept: list[RobotGrasps] = []
    total, size = 0, max(8 * n, 256)
    for _ in range(max_rounds):
        check_budget()
        valid, candidates = sample_grasp_candidates(
            caster, size, gripper_width=gripper.max_opening, mu=mu, rng=rng, faces=faces
        )
        stats["candidates"] += size
        candidates = candidates.take(valid)
        stats["antipodal"] += len(candidates)
        high = reachable_over(candidates.contacts, view.plane)
        stats["low"] += int((~high).sum())
        candidates = candidates.take(high)
        # the pairs highest over the support first (the table blocks the low ones), then the best quality
        low = (candidates.contacts @ view.plane[:3] + view.plane[3]).min(axis=1)
        candidates = candidates.take(np.lexsort((-candidates.quality, -np.floor(low / HEIGHT_STEP))))
        for rows in np.array_split(np.arange(len(candidates)), max(1, len(candidates) // max(n, 32))):
            if total >= n or len(rows) == 0:
                break
            found = candidates.take(rows)
            choice, landing = pose_contacts(caster, checker, gripper, found.contacts, rolls=rolls, mu=mu)
            stats["checked"] += len(rows)
            stats["collision_rejected"] += int((~choice.collision_free).sum())
            stats["jaw_rejected"] += int((choice.collision_free & ~landing.landed).sum())
            ok = landing.landed
            kept.append(
                RobotGrasps(
                    landing.grasps.take(ok), landing.pose[ok], choice.clearance[ok], np.zeros(int(ok.sum()))
                )
            )
            total += int(ok.sum())
        if total >= n:
            break
        size = min(MAX_ROUND, 2 * size)
    t2 = time.perf_counter()
    found_all = _joined(kept)
    found_all = found_all.take(np.arange(min(n, len(found_all))))
    robust = robust_quality(caster, gripper, found_all.pose, mu, rng, model)
    found_all = RobotGrasps(found_all.grasps, found_all.pose, found_all.clearance, robust)
    order = np.lexsort((-found_all.grasps.quality, -found_all.robust_quality))
    result_grasps = found_all.take(order)
    stats["kept"] = len(result_grasps)
    done = time.perf_counter()
    timing = {"build": (t1 - t0) * 1e3, "poses": (t2 - t1) * 1e3, "robust": (done - t2) * 1e3}
    timing["total"] = (done - t0) * 1e3
    observed = (result_grasps.grasps.faces < view.n_observed) & (result_grasps.grasps.faces >= 0)
    return PartialPlan(RobotPlanResult(result_grasps, stats, timing), observed, timing)
