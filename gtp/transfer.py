"""Carrying stored grasps from a stored part onto a query part (METHOD.md step 7)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gtp.grasps import DEFAULT_GRIPPER_WIDTH, DEFAULT_MU, Grasps, close_jaws
from gtp.rays import RayCaster
from gtp.superquadric import Superquadric

METHODS = ("paper",)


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
) -> TransferResult:
    """TransferResult of carrying a stored part's grasps onto a part of the query mesh.

    source, grasps : the stored part's superquadric and grasps (in the stored object's frame)
    target         : the query part's superquadric; mesh, part_faces: the query mesh and the part's faces
    method "paper" : the study's transfer: move the contacts by the rigid transform between the two
                     superquadric frames, then cast the line through the moved contacts onto the query
                     part; no hit, or a pair that is not a valid grasp on the query mesh, is invalid.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    k = len(grasps)
    if k == 0:
        return TransferResult.empty()
    caster = caster or RayCaster(mesh)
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
