"""Split-merge segmentation of a mesh into superquadric parts (METHOD.md step 3).

Split: fit one superquadric to a point set and cut the set by the plane through its centroid orthogonal
to its primary inertial axis; recurse until a depth limit or until the fit is good enough. Merge:
bottom-up, the pair of neighbouring subsets whose union fits best is merged, but only when the merged
superquadric is no larger than the two apart. The merge history is a forest of binary trees; the parts
are the nodes at the top `levels` levels of each tree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from gtp import tol
from gtp.budget import check_budget
from gtp.fitting import FitResult, fit_superquadrics
from gtp.superquadric import Superquadric
from gtp.surface import SurfaceFrame, canonical_triangles, frame_of, local_sample, settle_eigenvectors

# The stream the fits' subsamples are drawn from: fixed, so that the cut depends on the surface alone.
DRAWS_SEED = 0
# Fit errors closer than this fraction of the object's size are ties (_Segmenter.settled).
_SETTLE = 1e-9


@dataclass(frozen=True)
class SegmentParams:
    """Settings of split-merge; the defaults were chosen by measurement (bench/bench_segmentation.py).

    n_samples     : surface points the mesh is reduced to
    fit_points    : at most this many points per superquadric fit (a seeded subsample)
    max_depth     : split recursion limit (at most 2^max_depth leaves)
    split_error   : stop splitting a subset whose mean radial fit error, relative to the object's
                    bounding diagonal, is below this
    min_points    : never split a subset into halves smaller than this
    merge_ratio   : merge two subsets when V(merged) <= merge_ratio * (V1 + V2)
    merge_rule    : "volume" (the study's: the union's superquadric is no larger), "error" (the union
                    fits about as well as the two apart: error <= merge_error_growth x basis) or "either"
    merge_error_basis : "min" (the better-fitting of the two) or "mean" (their point-weighted mean)
    levels        : how many top levels of each merge tree to keep (k of METHOD.md)
    neighbours    : "adjacent" (spatially touching subsets) or "all"
    split_axes    : "primary" (the study's cut) or "best" (try the three inertial axes, keep the best)
    split_positions : 1 cuts through the centroid (the study); n > 1 also tries the n - 1 places along
                    the axis where the cross-section changes most, keeping the cut whose halves fit best
    search_points : points per fit when comparing candidate cuts
    """

    n_samples: int = 3000
    fit_points: int = 250
    max_depth: int = 4
    split_error: float = 0.004
    min_points: int = 40
    merge_ratio: float = 1.0
    levels: int = 1
    neighbours: str = "adjacent"
    split_axes: str = "primary"
    split_positions: int = 4
    merge_rule: str = "either"
    merge_error_growth: float = 2.0
    merge_error_basis: str = "min"
    search_points: int = 150


@dataclass(frozen=True)
class Part:
    """One part of a segmented mesh.

    index        : position in Segmentation.parts
    superquadric : the part's fitted solid
    face_indices : (f_p,) int faces of the mesh labelled with this part
    points       : (n_p, 3) float surface samples of the part
    error        : mean radial fit error, mesh units
    """

    index: int
    superquadric: Superquadric
    face_indices: np.ndarray
    points: np.ndarray
    error: float

    @property
    def n_faces(self) -> int:
        return int(len(self.face_indices))


@dataclass(frozen=True)
class Segmentation:
    """Parts of a mesh and (f,) int face_labels: the part index of every face."""

    parts: tuple[Part, ...]
    face_labels: np.ndarray
    n_leaves: int = 0
    merges: int = 0


@dataclass
class _Node:
    members: np.ndarray  # (n_s,) int indices into the sample points
    fit: FitResult
    children: tuple[int, int] | None = None
    depth_from_root: int = 0
    neighbours: set[int] = field(default_factory=set)


class _Segmenter:
    def __init__(self, points: np.ndarray, params: SegmentParams, rng: np.random.Generator, diag: float):
        self.points = points
        self.params = params
        self.rng = rng
        self.diag = diag
        self.nodes: list[_Node] = []
        self._pair_fits: dict[tuple[int, int], FitResult] = {}
        # Fits by the exact (ordered) point indices they used: split and merge fit some sets twice
        # (a leaf, a half small enough to be used whole), and a fit depends on nothing else.
        self._fits: dict[bytes, FitResult] = {}

    def draw(self, members: np.ndarray, n_points: int | None = None) -> np.ndarray:
        """(n_f,) int the points a fit of the (n_s,) int set uses: a seeded subsample of n_points."""
        n_points = n_points or self.params.fit_points
        if len(members) > n_points:
            return np.sort(self.rng.choice(members, n_points, replace=False))
        return members

    def fit_drawn(self, drawn: list[np.ndarray]) -> list[FitResult]:
        """FitResult of each (n_f,) int drawn set, the ones not fitted before solved in one batch."""
        check_budget()
        keys = [members.tobytes() for members in drawn]
        missing = {key: members for key, members in zip(keys, drawn, strict=True) if key not in self._fits}
        fits = fit_superquadrics([self.points[members] for members in missing.values()], retry_poor=False)
        self._fits.update(zip(missing, fits, strict=True))
        return [self._fits[key] for key in keys]

    def fit_many(self, sets: list[np.ndarray], n_points: int | None = None) -> list[FitResult]:
        """FitResult of each (n_s,) int index set, subsampled to n_points, solved in one batch.

        The subsamples are drawn in order, so the random stream (and every result) is that of
        fitting the sets one by one.
        """
        return self.fit_drawn([self.draw(members, n_points) for members in sets])

    def settled(self, error: float | np.ndarray) -> np.ndarray:
        """Errors (mesh units) rounded to a sliver of the object's size: errors that differ by rounding
        alone (a symmetric object's mirror-image candidates) tie, and ties go by order."""
        return np.round(np.asarray(error) / (_SETTLE * self.diag))

    def relative_error(self, fit: FitResult) -> float:
        return fit.error / self.diag if fit.converged else np.inf

    # ---- split --------------------------------------------------------------------------------
    def _cuts(self, members: np.ndarray, axis: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Candidate (lower, upper) halves of a set cut by planes orthogonal to axis.

        The study's cut goes through the centroid; with split_positions > 1 the plane is also tried
        where the cross-section changes most along the axis.
        """
        centred = self.points[members] - self.points[members].mean(axis=0)
        t = centred @ axis
        offsets = [0.0]
        if self.params.split_positions > 1:
            offsets += _profile_breaks(t, centred - t[:, None] * axis, self.params.split_positions - 1)
        cuts = []
        for offset in offsets:
            side = t > offset
            lo, hi = members[~side], members[side]
            if min(len(lo), len(hi)) >= self.params.min_points:
                cuts.append((lo, hi))
        return cuts

    def split(self, members: np.ndarray, depth: int, leaves: list[np.ndarray]) -> None:
        p = self.params
        drawn = self.draw(members)
        if depth >= p.max_depth or len(members) < 2 * p.min_points:
            # A leaf whatever its fit says: its subsample is drawn, so the random stream is that of
            # fitting it, but the fit is skipped.
            leaves.append(members)
            return
        (fit,) = self.fit_drawn([drawn])
        if self.relative_error(fit) < p.split_error:
            leaves.append(members)
            return
        pts = self.points[members]
        centred = pts - pts.mean(axis=0)
        evals, evecs = np.linalg.eigh(centred.T @ centred)
        evecs = settle_eigenvectors(evals, evecs)
        axes = [evecs[:, 2]] if p.split_axes == "primary" else [evecs[:, 2], evecs[:, 1], evecs[:, 0]]
        cuts = [cut for axis in axes for cut in self._cuts(members, axis)]
        if not cuts:
            leaves.append(members)
            return
        best = cuts[0]
        if len(cuts) > 1:
            # Keep the cut whose two halves are best explained by one superquadric each.
            fits = iter(self.fit_many([h for cut in cuts for h in cut], p.search_points))
            scores = [sum(next(fits).error * len(h) for h in cut) for cut in cuts]
            best = cuts[int(np.argmin(self.settled(np.array(scores) / len(members))))]
        self.split(best[0], depth + 1, leaves)
        self.split(best[1], depth + 1, leaves)

    # ---- merge --------------------------------------------------------------------------------
    def pair_fits(self, pairs: list[tuple[int, int]]) -> list[FitResult]:
        """FitResult of the union of each (a, b) pair of nodes; each pair is fitted once, new ones batched."""
        keys = [(min(a, b), max(a, b)) for a, b in pairs]
        missing = [key for key in dict.fromkeys(keys) if key not in self._pair_fits]
        unions = [np.concatenate((self.nodes[a].members, self.nodes[b].members)) for a, b in missing]
        self._pair_fits.update(zip(missing, self.fit_many(unions), strict=True))
        return [self._pair_fits[key] for key in keys]

    def merge(self, leaves: list[np.ndarray], leaf_adjacency: set[tuple[int, int]]) -> list[int]:
        p = self.params
        for members, fit in zip(leaves, self.fit_many(leaves), strict=True):
            self.nodes.append(_Node(members, fit))
        active = set(range(len(leaves)))
        for a, b in leaf_adjacency:
            self.nodes[a].neighbours.add(b)
            self.nodes[b].neighbours.add(a)
        while len(active) > 1:
            check_budget()
            pairs = []
            for a in sorted(active):
                others = self.nodes[a].neighbours if p.neighbours == "adjacent" else active - {a}
                for b in sorted(others):
                    if b > a and b in active:
                        pairs.append((a, b))
            candidates = []
            for (a, b), fit in zip(pairs, self.pair_fits(pairs), strict=True):
                if fit.converged:
                    candidates.append((fit.error, a, b, fit))
            candidates.sort(key=lambda c: (self.settled(c[0]), c[1], c[2]))
            merged = False
            for _, a, b, fit in candidates:
                fa, fb = self.nodes[a].fit, self.nodes[b].fit
                apart = fa.volume + fb.volume
                na, nb = len(self.nodes[a].members), len(self.nodes[b].members)
                if p.merge_error_basis == "min":
                    basis = min(fa.error, fb.error)
                else:
                    basis = (fa.error * na + fb.error * nb) / (na + nb)
                by_volume = fit.volume <= p.merge_ratio * apart
                by_error = fit.error <= max(p.merge_error_growth * basis, p.split_error * self.diag)
                if (by_volume and p.merge_rule != "error") or (by_error and p.merge_rule != "volume"):
                    node = _Node(np.concatenate((self.nodes[a].members, self.nodes[b].members)), fit, (a, b))
                    node.neighbours = (self.nodes[a].neighbours | self.nodes[b].neighbours) - {a, b}
                    new = len(self.nodes)
                    self.nodes.append(node)
                    for other in node.neighbours:
                        self.nodes[other].neighbours.add(new)
                    active -= {a, b}
                    active.add(new)
                    merged = True
                    break
            if not merged:
                break
        return sorted(active)

    def cut(self, roots: list[int]) -> list[int]:
        """Nodes on the frontier of the top `levels` levels of each tree."""
        frontier: list[int] = []
        stack = [(r, 1) for r in roots]
        while stack:
            node, level = stack.pop()
            children = self.nodes[node].children
            if children is None or level >= self.params.levels:
                frontier.append(node)
            else:
                stack.extend((c, level + 1) for c in children)
        return sorted(frontier)


def _profile_breaks(t: np.ndarray, radial: np.ndarray, count: int, bins: int = 24) -> list[float]:
    """Up to `count` positions along t where the set's cross-section changes most.

    The set is binned along t; in each bin the surface density (points per unit length) and the
    distance of the points from the axis are taken, and a part boundary is where either jumps between
    neighbouring bins (a neck, a shoulder, a handle leaving a body).
    t : (n,) float positions along the axis; radial : (n, 3) float offsets orthogonal to it
    """
    lo, hi = float(t.min()), float(t.max())
    if hi - lo <= 0:
        return []
    edges = np.linspace(lo, hi, bins + 1)
    which = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, bins - 1)
    counts = np.bincount(which, minlength=bins).astype(np.float64)
    radius = np.bincount(which, weights=np.linalg.norm(radial, axis=1), minlength=bins) / np.maximum(
        counts, 1
    )
    signal = np.column_stack(
        (np.log(counts + 1.0), np.log(radius + tol.RADIUS_FLOOR * radius.max() + tol.TINY))
    )
    jump = np.abs(np.diff(signal, axis=0)).max(axis=1)  # (bins - 1,) at the inner edges
    jump[: bins // 10] = 0.0
    jump[bins - 1 - bins // 10 :] = 0.0
    order = np.argsort(-jump, kind="stable")[:count]
    return [float(edges[i + 1]) for i in order if jump[i] > 0.1]


def _adjacency(points: np.ndarray, labels: np.ndarray) -> set[tuple[int, int]]:
    """Pairs of labels whose points touch: joined by a short k-nearest-neighbour edge."""
    tree = cKDTree(points)
    dist, idx = tree.query(points, k=7)
    spacing = float(np.median(dist[:, 1]))
    close = dist[:, 1:] <= 3.0 * spacing  # (n, 6)
    a = np.repeat(labels, 6)[close.ravel()]
    b = labels[idx[:, 1:]].ravel()[close.ravel()]
    cross = a != b
    pairs = np.unique(np.sort(np.column_stack((a[cross], b[cross])), axis=1), axis=0)
    return {(int(x), int(y)) for x, y in pairs}


def segment_points(
    points: np.ndarray, *, params: SegmentParams, rng: np.random.Generator, diag: float
) -> tuple[np.ndarray, list[FitResult], int, int]:
    """(n,) int part label per point, the parts' fits, leaf count and merge count."""
    segmenter = _Segmenter(points, params, rng, diag)
    leaves: list[np.ndarray] = []
    segmenter.split(np.arange(len(points)), 0, leaves)
    leaf_labels = np.empty(len(points), dtype=np.int64)
    for i, members in enumerate(leaves):
        leaf_labels[members] = i
    roots = segmenter.merge(leaves, _adjacency(points, leaf_labels))
    parts = segmenter.cut(roots)
    labels = np.empty(len(points), dtype=np.int64)
    for i, node in enumerate(parts):
        labels[segmenter.nodes[node].members] = i
    merges = len(segmenter.nodes) - len(leaves)
    return labels, [segmenter.nodes[node].fit for node in parts], len(leaves), merges


def segment_mesh(
    mesh: trimesh.Trimesh, *, seed: int = 0, params: SegmentParams | None = None
) -> Segmentation:
    """Segmentation of the mesh into superquadric parts: a property of its surface.

    The cut is made in the surface's own frame on its grid sample (gtp.surface), and the fits draw
    their subsamples from a fixed stream, so the same surface is cut the same way whatever the order
    of its faces and vertices, its pose and its triangulation. seed is accepted for the callers that
    pass one and changes nothing.
    """
    del seed
    params = params or SegmentParams()
    triangles = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces, dtype=np.int64)]
    canonical = canonical_triangles(triangles)  # the frame and the sample add up in one order
    frame = frame_of(canonical)
    local = local_sample(canonical, params.n_samples, frame)
    points = frame.to_world(local)
    rng = np.random.default_rng(DRAWS_SEED)
    point_labels, fits, n_leaves, merges = segment_points(local, params=params, rng=rng, diag=frame.diagonal)
    face_labels = _face_labels(
        local, point_labels, frame.to_local(triangles.reshape(-1, 3)).reshape(-1, 3, 3)
    )
    # A part that no face centroid is nearest to has no faces to carry grasps: drop it, renumber.
    kept = [i for i in range(len(fits)) if np.any(face_labels == i)]
    renumber = np.full(len(fits), -1, dtype=np.int64)
    renumber[kept] = np.arange(len(kept))
    face_labels = renumber[face_labels]
    parts = []
    for index, old in enumerate(kept):
        fit = fits[old]
        members = np.flatnonzero(point_labels == old)
        sq = fit.superquadric if fit.superquadric is not None else _box_superquadric(local[members])
        parts.append(
            Part(
                index, _to_world(sq, frame), np.flatnonzero(face_labels == index), points[members], fit.error
            )
        )
    return Segmentation(tuple(parts), face_labels, n_leaves, merges)


def _face_labels(points: np.ndarray, labels: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(f,) int the label of each of the (f, 3, 3) triangles: that of the sample point nearest its
    centroid; for a face large beside the sample's spacing, the most common label of the points nearest
    four places on it (its centroid, and halfway from there to each corner: the centroids of the four
    triangles that split it in four), the centroid's on a tie. So a large face is labelled by where most
    of its area lies, and one split in four as its quarters vote."""
    centroid = triangles.mean(axis=1)  # (f, 3)
    tree = cKDTree(points)
    face_labels = labels[tree.query(centroid)[1]]
    edges = np.linalg.norm(triangles - np.roll(triangles, 1, axis=1), axis=2).max(axis=1)
    area = np.linalg.norm(
        np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]), axis=1
    )
    spacing = np.sqrt(area.sum() / 2 / max(len(points), 1))
    large = np.flatnonzero(edges > spacing)
    if len(large):
        corners = (centroid[large, None] + triangles[large]) / 2  # (l, 3, 3)
        votes = np.column_stack(
            (face_labels[large], labels[tree.query(corners.reshape(-1, 3))[1]].reshape(-1, 3))
        )
        support = (votes[:, :, None] == votes[:, None, :]).sum(axis=2)  # (l, 4) probes agreeing with each
        face_labels[large] = votes[np.arange(len(large)), np.argmax(support, axis=1)]
    return face_labels


def _to_world(sq: Superquadric, frame: SurfaceFrame) -> Superquadric:
    """The superquadric of the surface frame moved into the world."""
    return Superquadric(sq.shape, sq.scale, frame.rotation.T @ sq.rotation, frame.to_world(sq.translation))


def _box_superquadric(points: np.ndarray) -> Superquadric:
    """An ellipsoid over the points' bounding box: the stand-in for a part whose fit failed."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return Superquadric(np.ones(2), np.maximum((hi - lo) / 2, tol.GEOMETRY_SLACK), np.eye(3), (hi + lo) / 2)


def score_segmentation(
    predicted: np.ndarray, truth: np.ndarray, weights: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """Mean per-part IoU of face labels and (t,) float IoU of each true part.

    Predicted parts are matched one-to-one to true parts to maximise total IoU (Hungarian); a true part
    left unmatched scores 0. weights: optional (f,) float per-face weights (e.g. areas); counts if None.
    """
    from scipy.optimize import linear_sum_assignment

    predicted = np.asarray(predicted, dtype=np.int64)
    truth = np.asarray(truth, dtype=np.int64)
    w = np.ones(len(truth)) if weights is None else np.asarray(weights, dtype=np.float64)
    true_ids, t_idx = np.unique(truth, return_inverse=True)
    pred_ids, p_idx = np.unique(predicted, return_inverse=True)
    inter = np.zeros((len(true_ids), len(pred_ids)))
    np.add.at(inter, (t_idx, p_idx), w)
    sizes_t, sizes_p = inter.sum(axis=1), inter.sum(axis=0)
    iou = inter / (sizes_t[:, None] + sizes_p[None, :] - inter)
    rows, cols = linear_sum_assignment(-iou)
    per_part = np.zeros(len(true_ids))
    per_part[rows] = iou[rows, cols]
    return float(per_part.mean()), per_part
