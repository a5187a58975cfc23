"""Carrying stored grasps from a stored part onto a query part (METHOD.md step 7)."""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from gtp.budget import check_budget
from gtp.grasps import DEFAULT_GRIPPER_WIDTH, DEFAULT_MU, Grasps, close_jaws, perpendicular_basis
from gtp.rays import RayCaster
from gtp.superquadric import Superquadric

METHODS = ("paper", "gtp")
# gtp's transfer. Landing: rings of jaw axes tried around the moved axis (radians, each ring with
# _REFINE_AZIMUTHS directions); the largest turn from the moved axis a landed grasp may take; steps of
# turning the axis towards the contact normals' bisector; landings below _GOOD_QUALITY (or invalid)
# retry from centres moved off the axis. How far off the moved axis the jaws may land: _MAX_SHIFT
# metres, or _RESIDUAL_SLACK times the part alignment's residual when that is larger.
_REFINE_CONES = (0.06, 0.14, 0.25, 0.4, 0.6)
_REFINE_AZIMUTHS = 8
_MAX_TURN = 0.7
_BISECTOR_STEPS = 3
_GOOD_QUALITY = 0.9
_MAX_SHIFT = 0.005
_RESIDUAL_SLACK = 1.5
# Part alignment: ICP steps, surface points used (at most), and points used to screen the 24 layouts.
_ICP_ITERATIONS = 10
_MAX_ALIGN_POINTS = 400
_SCREEN_POINTS = 120


@dataclass(frozen=True)
class TransferResult:
    """The transferred grasps that came out valid on the query mesh.

    grasps       : Grasps, valid only, in the query mesh's frame
    source_index : (v,) int, for each valid grasp the index of the stored grasp it came from
    attempted    : how many stored grasps were carried over
    valid        : how many came out valid (= len(grasps))
    """

    grasps: Grasps
    source_index: np.ndarray
    attempted: int
    valid: int

    @classmethod
    def empty(cls, attempted: int = 0) -> TransferResult:
        return cls(Grasps.empty(), np.zeros(0, dtype=np.int64), attempted, 0)


def target_from_source(source: Superquadric, target: Superquadric) -> np.ndarray:
    """(4, 4) rigid transform taking the source part's frame onto the target part's frame."""
    return target.world_from_part @ np.linalg.inv(source.world_from_part)


def cast_line_on_part(
    caster: RayCaster, points: np.ndarray, directions: np.ndarray, part_faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where m lines meet a part's surface from either end.

    Each line goes through points[i] along directions[i]. Its first crossing of a face of the part,
    coming from far along -direction, is contact 1; from far along +direction, contact 2.
    Returns (m,) bool hit, (m, 3) c1, (m,) int f1, (m, 3) c2, (m,) int f2.
    """
    m = len(points)
    reach = 2.0 * caster.scale
    on_part = np.zeros(len(caster.mesh.faces), dtype=bool)
    on_part[part_faces] = True
    ends = []
    for sign in (-1.0, 1.0):
        origins = points + sign * reach * directions
        rays, where, faces = caster.all_hits(origins, -sign * directions)
        keep = on_part[faces]
        rays, where, faces = rays[keep], where[keep], faces[keep]
        distance = np.linalg.norm(where - origins[rays], axis=1)
        best = np.full(m, np.inf)
        np.minimum.at(best, rays, distance)
        first = distance <= best[rays]
        found = np.zeros(m, dtype=bool)
        contact = np.full((m, 3), np.nan)
        face = np.full(m, -1, dtype=np.int64)
        found[rays[first]] = True
        contact[rays[first]] = where[first]
        face[rays[first]] = faces[first]
        ends.append((found, contact, face))
    (h1, c1, f1), (h2, c2, f2) = ends
    return h1 & h2, c1, f1, c2, f2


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


_AXIS_MAPS = _proper_axis_maps()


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

    def apply(self, points: np.ndarray) -> np.ndarray:
        return points @ self.linear.T + self.offset


def _subsample(points: np.ndarray, n: int) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).astype(np.int64)]


def _kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation best moving (n, 3) source onto (n, 3) target (least squares)."""
    cs, ct = source.mean(axis=0), target.mean(axis=0)
    u, _, vt = np.linalg.svd((source - cs).T @ (target - ct))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rotation, ct - rotation @ cs


def align_parts(
    source: Superquadric, source_points: np.ndarray, target: Superquadric, target_points: np.ndarray
) -> PartAlignment:
    """PartAlignment of a stored part onto a query part from their superquadrics and surface samples.

    source_points, target_points : (n_s, 3), (n_t, 3) float surface samples of each part, own frames
    """
    src = _subsample(np.asarray(source_points, dtype=np.float64), _MAX_ALIGN_POINTS)
    dst = _subsample(np.asarray(target_points, dtype=np.float64), _MAX_ALIGN_POINTS)
    tree = cKDTree(dst)
    # Stored part frame, normalised by its scales -> query box laid by a symmetric axis map.
    normalise = np.diag(1.0 / source.scale) @ source.rotation.T  # world -> unit box of the source
    # The 24 layouts are screened on a coarser sample, both ways (stored onto query and back).
    src_screen = _subsample(src, _SCREEN_POINTS)
    dst_screen = _subsample(dst, _SCREEN_POINTS)
    screen_tree = cKDTree(dst_screen)
    linears = target.rotation @ np.diag(target.scale) @ _AXIS_MAPS @ normalise  # (24, 3, 3)
    offsets = target.translation - linears @ source.translation  # (24, 3)
    best: PartAlignment | None = None
    for linear, offset in zip(linears, offsets, strict=True):
        mapped = src_screen @ linear.T + offset
        forward = screen_tree.query(mapped)[0].mean()
        backward = cKDTree(mapped).query(dst_screen)[0].mean()
        score = 0.5 * (forward + backward)
        if best is None or score < best.residual:
            best = PartAlignment(linear, offset, float(score))
    assert best is not None
    linear, offset = best.linear, best.offset
    distance, nearest = tree.query(src @ linear.T + offset)
    residual = float(distance.mean())
    for _ in range(_ICP_ITERATIONS):
        check_budget()
        mapped = src @ linear.T + offset
        # Trim the worst fifth: parts rarely overlap everywhere.
        keep = (
            distance <= np.partition(distance, int(0.8 * (len(distance) - 1)))[int(0.8 * (len(distance) - 1))]
        )
        rotation, shift = _kabsch(mapped[keep], dst[nearest[keep]])
        new_linear, new_offset = rotation @ linear, rotation @ offset + shift
        new_distance, new_nearest = tree.query(src @ new_linear.T + new_offset)
        new_residual = float(new_distance.mean())
        if new_residual >= residual:
            break
        linear, offset, distance, nearest = new_linear, new_offset, new_distance, new_nearest
        improved = residual - new_residual
        residual = new_residual
        if improved < 1e-3 * residual:
            break
    return PartAlignment(linear, offset, residual)


def _bracket(
    caster: RayCaster, centres: np.ndarray, directions: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The stretch of material each line crosses nearest to its centre point.

    For m lines (centre, direction): when the centre is inside material, the contacts are the first
    surfaces met going backwards and forwards; otherwise the nearer of the material stretches that
    start at the first surface ahead or behind. Returns (m,) bool found, c1, f1 (entry), c2, f2 (exit).
    """
    normals = caster.face_normals
    offset = caster.offset
    hf, pf, ff = caster.first_hits(centres, directions)
    hb, pb, fb = caster.first_hits(centres, -directions)
    exit_ahead = hf & (np.einsum("md,md->m", normals[np.maximum(ff, 0)], directions) > 0)
    entry_behind = hb & (np.einsum("md,md->m", normals[np.maximum(fb, 0)], directions) < 0)
    inside = exit_ahead & entry_behind
    c1, f1 = pb.copy(), fb.copy()
    c2, f2 = pf.copy(), ff.copy()
    found = inside.copy()
    outside = np.flatnonzero(~inside)
    if len(outside):
        best_gap = np.full(len(outside), np.inf)
        for sign, hit, point, face in ((1.0, hf, pf, ff), (-1.0, hb, pb, fb)):
            d = sign * directions[outside]
            entering = hit[outside] & (np.einsum("md,md->m", normals[np.maximum(face[outside], 0)], d) < 0)
            start = point[outside]
            h2, p2, f2_ = caster.first_hits(np.where(entering[:, None], start, 0.0) + offset * d, d)
            ok = entering & h2 & (np.einsum("md,md->m", normals[np.maximum(f2_, 0)], d) > 0)
            gap = np.where(ok, np.linalg.norm(start - centres[outside], axis=1), np.inf)
            better = gap < best_gap
            rows = outside[better]
            best_gap[better] = gap[better]
            found[rows] = True
            # Contact 1 is where the jaw axis (along +direction) enters the material.
            if sign > 0:
                c1[rows], f1[rows], c2[rows], f2[rows] = (
                    start[better],
                    face[outside][better],
                    p2[better],
                    f2_[better],
                )
            else:
                c1[rows], f1[rows], c2[rows], f2[rows] = (
                    p2[better],
                    f2_[better],
                    start[better],
                    face[outside][better],
                )
    return found, c1, f1, c2, f2


def _cone_directions(axes: np.ndarray) -> np.ndarray:
    """(k, D, 3) float: each (k, 3) unit axis and rings of directions around it (D = 1 + rings x azimuths)."""
    e1, e2 = perpendicular_basis(axes)
    out = [axes]
    for ring, angle in enumerate(_REFINE_CONES):
        check_budget()
        for j in range(_REFINE_AZIMUTHS):
            phi = 2 * np.pi * (j + 0.5 * (ring % 2)) / _REFINE_AZIMUTHS
            out.append(np.cos(angle) * axes + np.sin(angle) * (np.cos(phi) * e1 + np.sin(phi) * e2))
    return np.stack(out, axis=1)


def _antipodal_from(
    caster: RayCaster, contacts: np.ndarray, faces: np.ndarray, found: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For contacts on the surface, where a ray pushed in along each one's inward normal leaves the material.

    Returns (k,) bool hit, (k, 3) the far point, (k,) int its face.
    """
    inward = -caster.face_normals[np.maximum(faces, 0)]
    start = np.where(found[:, None], contacts, 0.0) + caster.offset * inward
    hit, far, far_face = caster.first_hits(start, inward)
    return hit & found, far, far_face


def _land_refined(
    caster: RayCaster,
    centres: np.ndarray,
    axes: np.ndarray,
    *,
    gripper_width: float,
    mu: float,
    slack: float = _MAX_SHIFT,
) -> tuple[np.ndarray, Grasps]:
    """(k,) bool valid and k grasps landed from moved centres and axes (see _land_near).

    Grasps that find no valid landing from their own centre, or only one below _GOOD_QUALITY, try
    again from centres moved off the axis by up to `slack`, within the same bounds; the best is kept.
    """
    valid, grasps = _land_near(
        caster, centres, axes, centres, gripper_width=gripper_width, mu=mu, slack=slack
    )
    retry = np.flatnonzero(~valid | (grasps.quality < _GOOD_QUALITY))
    if len(retry) == 0:
        return valid, grasps
    e1, e2 = perpendicular_basis(axes[retry])
    for radius in (0.5 * slack, slack):
        for phi in np.linspace(0, 2 * np.pi, 6, endpoint=False):
            start = centres[retry] + radius * (np.cos(phi) * e1 + np.sin(phi) * e2)
            ok, landed = _land_near(
                caster, start, axes[retry], centres[retry], gripper_width=gripper_width, mu=mu, slack=slack
            )
            better = ok & (~valid[retry] | (landed.quality > grasps.quality[retry]))
            if np.any(better):
                rows = retry[better]
                valid[rows] = True
                grasps = _replace_rows(grasps, rows, landed.take(better))
    return valid, grasps


def _replace_rows(grasps: Grasps, rows: np.ndarray, new: Grasps) -> Grasps:
    contacts, normals = grasps.contacts.copy(), grasps.normals.copy()
    quality, faces = grasps.quality.copy(), grasps.faces.copy()
    contacts[rows], normals[rows], quality[rows], faces[rows] = (
        new.contacts,
        new.normals,
        new.quality,
        new.faces,
    )
    return Grasps(contacts, normals, quality, faces)


def _land_near(
    caster: RayCaster,
    centres: np.ndarray,
    axes: np.ndarray,
    anchors: np.ndarray,
    *,
    gripper_width: float,
    mu: float,
    slack: float = _MAX_SHIFT,
) -> tuple[np.ndarray, Grasps]:
    """(k,) bool valid and k grasps: each moved grasp landed and re-optimised locally for antipodality.

    Candidates for each moved grasp (centre, axis): the material stretch its axis crosses nearest the
    centre, the same for axes turned within the refinement cones, antipodal pairs grown from the
    landed contacts (in along one contact's inward normal to the far side, and once more from there),
    and axes turned step by step towards the bisector of the landed contacts' normals. The valid
    candidate of highest quality is kept if its axis turns at most _MAX_TURN from the moved axis and
    its centre lies within half its width (plus `slack`) of the moved axis line, the line through
    `anchors` (the moved centres) along `axes`.
    """
    k = len(centres)
    directions = _cone_directions(axes)  # (k, D, 3)
    d = directions.shape[1]
    found, c1, f1, c2, f2 = _bracket(caster, np.repeat(centres, d, axis=0), directions.reshape(-1, 3))
    pairs = [
        (found.reshape(k, d), c1.reshape(k, d, 3), f1.reshape(k, d), c2.reshape(k, d, 3), f2.reshape(k, d))
    ]
    base_found, base_c1, base_f1 = pairs[0][0][:, 0], pairs[0][1][:, 0], pairs[0][2][:, 0]
    base_c2, base_f2 = pairs[0][3][:, 0], pairs[0][4][:, 0]
    # Jaw 1 stays, jaw 2 goes where jaw 1's inward normal leaves the material; then the reverse.
    hit, far, far_face = _antipodal_from(caster, base_c1, base_f1, base_found)
    pairs.append((hit[:, None], base_c1[:, None], base_f1[:, None], far[:, None], far_face[:, None]))
    hit2, back, back_face = _antipodal_from(caster, far, far_face, hit)
    pairs.append((hit2[:, None], back[:, None], back_face[:, None], far[:, None], far_face[:, None]))
    hit3, near, near_face = _antipodal_from(caster, base_c2, base_f2, base_found)
    pairs.append((hit3[:, None], near[:, None], near_face[:, None], base_c2[:, None], base_f2[:, None]))
    # Turn the axis, about the same centre, towards the bisector of the two contact normals: at an
    # antipodal pair n2 = -n1 = axis, so each step reduces the larger friction-cone angle.
    found_i, c1_i, f1_i, c2_i, f2_i = base_found, base_c1, base_f1, base_c2, base_f2
    axis_i = axes
    for _ in range(_BISECTOR_STEPS):
        n1 = caster.face_normals[np.maximum(f1_i, 0)]
        n2 = caster.face_normals[np.maximum(f2_i, 0)]
        bisector = n2 - n1
        length = np.linalg.norm(bisector, axis=1)
        step_ok = found_i & (length > 1e-9)
        axis_i = np.where(step_ok[:, None], bisector / np.maximum(length, 1e-12)[:, None], axis_i)
        found_i, c1_i, f1_i, c2_i, f2_i = _bracket(caster, centres, axis_i)
        found_i &= step_ok
        pairs.append((found_i[:, None], c1_i[:, None], f1_i[:, None], c2_i[:, None], f2_i[:, None]))
    ok_all, c1_all, f1_all, c2_all, f2_all = (
        np.concatenate(parts, axis=1) for parts in zip(*pairs, strict=True)
    )
    n = ok_all.shape[1]
    flat = ok_all.ravel()
    a = np.where(flat[:, None], c1_all.reshape(-1, 3), 0.0)
    b = np.where(flat[:, None], c2_all.reshape(-1, 3), 0.0)
    fa = np.where(flat, f1_all.ravel(), 0)
    fb = np.where(flat, f2_all.ravel(), 0)
    ok, candidates = close_jaws(caster, a, fa, b, fb, gripper_width=gripper_width, mu=mu)
    ok &= flat
    # Stay near the stored grasp: bounded turn of the axis and shift of the centre.
    width = np.maximum(candidates.width, 1e-12)
    axis = (b - a) / width[:, None]
    turn = np.einsum("md,md->m", axis, np.repeat(axes, n, axis=0))
    # Like the study's cast, the jaws may slide along the moved axis; off it they may move little.
    offset = 0.5 * (a + b) - np.repeat(anchors, n, axis=0)
    along = np.einsum("md,md->m", offset, np.repeat(axes, n, axis=0))
    off_axis = np.sqrt(np.maximum(np.einsum("md,md->m", offset, offset) - along**2, 0.0))
    ok &= (turn >= np.cos(_MAX_TURN)) & (off_axis <= 0.5 * width + slack)
    score = np.where(ok, candidates.quality, -1.0).reshape(k, n)
    choice = np.argmax(score, axis=1)
    return score[np.arange(k), choice] > 0, candidates.take(np.arange(k) * n + choice)


def transfer_grasps(
    source: Superquadric,
    grasps: Grasps,
    target: Superquadric,
    mesh: trimesh.Trimesh,
    part_faces: np.ndarray,
    *,
    gripper_width: float = DEFAULT_GRIPPER_WIDTH,
    mu: float = DEFAULT_MU,
    method: str = "paper",
    caster: RayCaster | None = None,
    source_points: np.ndarray | None = None,
    target_points: np.ndarray | None = None,
    alignment: PartAlignment | None = None,
) -> TransferResult:
    """TransferResult of carrying a stored part's grasps onto a part of the query mesh.

    source, grasps : the stored part's superquadric and grasps (in the stored object's frame)
    target         : the query part's superquadric; mesh, part_faces: the query mesh and the part's faces
    method "paper" : the study's transfer: move the contacts by the rigid transform between the two
                     superquadric frames, then cast the line through the moved contacts onto the query
                     part; no hit, or a pair that is not a valid grasp on the query mesh, is invalid.
    method "gtp"   : align the parts (scale-aware box layout chosen by surface overlay, refined by ICP of
                     source_points onto target_points, both required), move the grasp's centre and axis,
                     land the jaws on the material the axis crosses nearest the centre and re-optimise
                     the axis locally for antipodality; a grasp with no valid landing is invalid.
                     A precomputed `alignment` of the two parts may be passed instead of the samples.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    k = len(grasps)
    if k == 0:
        return TransferResult.empty()
    caster = caster or RayCaster(mesh)
    if method == "gtp":
        if alignment is None:
            if source_points is None or target_points is None:
                raise ValueError(
                    "method 'gtp' needs source_points and target_points (the parts' surface samples)"
                )
            alignment = align_parts(source, source_points, target, target_points)
        moved = alignment.apply(grasps.contacts.reshape(-1, 3)).reshape(k, 2, 3)
        axis = moved[:, 1] - moved[:, 0]
        length = np.linalg.norm(axis, axis=1)
        usable = length > 0
        axes = axis / np.where(usable, length, 1.0)[:, None]
        # The jaws may move off the moved axis by what the alignment leaves uncertain.
        slack = max(_MAX_SHIFT, _RESIDUAL_SLACK * alignment.residual)
        valid, landed = _land_refined(
            caster, moved.mean(axis=1), axes, gripper_width=gripper_width, mu=mu, slack=slack
        )
        valid &= usable
        return TransferResult(landed.take(valid), np.flatnonzero(valid), k, int(valid.sum()))
    part_faces = np.asarray(part_faces, dtype=np.int64)
    transform = target_from_source(source, target)
    moved = grasps.contacts @ transform[:3, :3].T + transform[:3, 3]  # (k, 2, 3)
    axis = moved[:, 1] - moved[:, 0]
    length = np.linalg.norm(axis, axis=1)
    usable = length > 0
    directions = axis / np.where(usable, length, 1.0)[:, None]
    midpoints = moved.mean(axis=1)
    hit, c1, f1, c2, f2 = cast_line_on_part(caster, midpoints, directions, part_faces)
    hit &= usable
    valid = np.zeros(k, dtype=bool)
    if np.any(hit):
        idx = np.flatnonzero(hit)
        ok, candidates = close_jaws(
            caster, c1[idx], f1[idx], c2[idx], f2[idx], gripper_width=gripper_width, mu=mu
        )
        valid[idx[ok]] = True
        result = candidates.take(ok)
    else:
        result = Grasps.empty()
    source_index = np.flatnonzero(valid)
    return TransferResult(result, source_index, k, int(valid.sum()))


# How many re-ranked candidates are aligned to the query part, and the weight of the alignment
# residual (relative to the query part's size) beside the similarity distance.
ALIGN_CANDIDATES = 6
ALIGNMENT_WEIGHT = 5.0


def rank_by_alignment(
    target: Superquadric,
    target_points: np.ndarray,
    sources: list[tuple[Superquadric, np.ndarray]],
    distances: np.ndarray,
    top_k: int,
) -> list[tuple[int, float, PartAlignment]]:
    """The top_k sources by distance plus how well their surface overlays the query part once aligned.

    sources   : (superquadric, (n_s, 3) surface sample) of each candidate stored part, best first
    distances : (c,) float their similarity distances
    Returns (index into sources, score, alignment) best first; only the first ALIGN_CANDIDATES are
    aligned (the rest keep their order behind them).
    """
    from gtp.similarity import part_size

    size = max(part_size(target), 1e-12)
    scored = []
    for index, (sq, points) in enumerate(sources[:ALIGN_CANDIDATES]):
        check_budget()
        alignment = align_parts(sq, points, target, target_points)
        scored.append(
            (float(distances[index]) + ALIGNMENT_WEIGHT * alignment.residual / size, index, alignment)
        )
    scored.sort(key=lambda item: (item[0], item[1]))
    return [(index, score, alignment) for score, index, alignment in scored[:top_k]]
