"""Carrying a library's grasps onto the query's parts, posing them for the hand, and planning where
carrying fell short (the middle stages of gtp.pipeline.transfer_onto)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np
import trimesh

from gtp.grasps import Grasps, assign_grasps
from gtp.gripper import Gripper
from gtp.knowledge import AVOID_TAG
from gtp.library import LibraryPart
from gtp.outcome import ADAPTED, TRANSFERRED, TransferredGrasps, objects
from gtp.poses import CollisionChecker
from gtp.ranking import fit_share
from gtp.rays import RayCaster
from gtp.registration import PartAlignment
from gtp.robot_grasps import plan_robot_grasps, pose_contacts
from gtp.robust import robust_quality
from gtp.segmentation import Segmentation
from gtp.transfer import TransferResult, transfer_grasps

# The pool's planning draws from default_rng([seed, POOL_SEED]), apart from the top-up's.
POOL_SEED = 2


@dataclass(frozen=True)
class Ranked:
    """A stored part chosen for a query part: its distance, its alignment ('gtp') and the share of its
    grasps that fit the gripper once mapped."""

    part_id: int
    distance: float
    alignment: PartAlignment | None
    fit_share: float


def plan_pool(
    mesh: trimesh.Trimesh,
    caster: RayCaster,
    checker: CollisionChecker,
    segmentation: Segmentation,
    gripper: Gripper,
    mu: float,
    seed: int,
    n: int,
) -> TransferredGrasps:
    """The pool's planned grasps: n robot grasps planned on the whole query (seeded apart
    from the top-up), those whose contacts lie on one query part, each assigned to it."""
    rng = np.random.default_rng([seed, POOL_SEED])
    result = plan_robot_grasps(mesh, n, gripper, mu, rng=rng, caster=caster, checker=checker)
    part = assign_grasps(result.grasps.grasps, segmentation.face_labels)
    return TransferredGrasps.planned(result.grasps.take(part >= 0), part[part >= 0])


def pose_on_query(
    caster: RayCaster,
    checker: CollisionChecker,
    gripper: Gripper,
    landed: TransferredGrasps,
    mu: float,
    rng: np.random.Generator,
) -> tuple[TransferredGrasps, tuple[int, int]]:
    """The landed grasps that have a collision-free pose whose jaws land on them, posed and with robust
    quality; and (collision rejected, jaw rejected) counts."""
    choice, landing = pose_contacts(caster, checker, gripper, landed.grasps.contacts, mu=mu)
    ok = landing.landed
    collision = int((~choice.collision_free).sum())
    jaw = int((choice.collision_free & ~ok).sum())
    kept = landed.take(ok)
    pose = landing.pose[ok]
    robust = robust_quality(caster, gripper, pose, mu, rng)
    # the contacts reported are where the pads stop at the recentred pose
    return replace(kept, grasps=landing.grasps.take(ok), pose=pose, robust_quality=robust), (collision, jaw)


def spans(grasps: Grasps) -> np.ndarray:
    """(g, 3) float c2 - c1 of each grasp."""
    return grasps.contacts[:, 1] - grasps.contacts[:, 0]


def rigid_fit(source: LibraryPart, gripper_width: float) -> float:
    return fit_share(spans(source.grasps), np.eye(3), gripper_width)


def carry_over(
    mesh: trimesh.Trimesh,
    caster: RayCaster,
    segmentation: Segmentation,
    ranked: list[list[Ranked]],
    stored: Mapping[int, LibraryPart],
    *,
    gripper_width: float,
    mu: float,
    method: str,
    max_carried: int,
) -> tuple[TransferredGrasps, int]:
    """Every matched stored part's grasps carried onto its query part: the valid ones, and how many tried.

    Parts tagged 'avoid' are skipped; grasps tagged 'avoid' are carried (they count in attempted) but
    dropped once landed."""
    found: list[TransferredGrasps] = []
    attempted = 0
    plan = carry_plan(segmentation, ranked, stored, max_carried)
    for part, part_ranked, takes in zip(segmentation.parts, ranked, plan, strict=True):
        for match, take in zip(part_ranked, takes, strict=True):
            if take == 0:
                continue
            source = stored[match.part_id]
            carried = transfer_grasps(
                source.superquadric, source.grasps.take(np.arange(take)), part.superquadric, mesh,
                part.face_indices, gripper_width=gripper_width, mu=mu, method=method, caster=caster,
                source_points=source.points, target_points=part.points, alignment=match.alignment,
            )  # fmt: skip
            attempted += carried.attempted
            kept = landed_grasps(carried, source, part.index, match.part_id)
            if len(kept.grasps):
                found.append(kept)
    return TransferredGrasps.concatenate(found), attempted


def carry_plan(
    segmentation: Segmentation,
    ranked: list[list[Ranked]],
    stored: Mapping[int, LibraryPart],
    max_carried: int,
) -> list[list[int]]:
    """Per query part and match, how many of the source's stored grasps (a prefix) to carry.

    Every one when all together are at most max_carried; otherwise each query part with something to
    carry gets max_carried // parts, shared over its matches in rank order (water-filling: an equal
    share each, what a short source leaves going to the next). A source tagged 'avoid' gives none.
    """
    counts = []
    for part, part_ranked in zip(segmentation.parts, ranked, strict=True):
        sources = [stored[m.part_id] for m in part_ranked]
        counts.append([0 if part.n_faces == 0 or AVOID_TAG in s.tags else len(s.grasps) for s in sources])
    if sum(map(sum, counts)) <= max_carried:
        return counts
    active = sum(1 for c in counts if sum(c) > 0)
    return [water_fill(c, max_carried // active) for c in counts]


def water_fill(capacity: list[int], budget: int) -> list[int]:
    """Shares of budget over sources in order, at most each one's capacity, as equal as they allow."""
    take = [0] * len(capacity)
    left = min(budget, sum(capacity))
    while left > 0:
        open_ = [i for i, c in enumerate(capacity) if take[i] < c]
        step = max(1, left // len(open_))
        for i in open_:
            give = min(step, capacity[i] - take[i], left)
            take[i] += give
            left -= give
            if left == 0:
                break
    return take


def landed_grasps(carried: TransferResult, source: LibraryPart, part: int, part_id: int) -> TransferredGrasps:
    """The valid carried grasps of one source part on query part `part`, with what their sources knew;
    those whose source grasp is tagged 'avoid' dropped."""
    index = carried.source_index  # (v,) into the source's grasps
    tags = source.grasp_tags[index]
    keep = np.array([AVOID_TAG not in t for t in tags], dtype=bool)
    k = len(index)
    faithful = carried.faithful
    landed_tags = objects(k, None)
    for i in range(k):
        landed_tags[i] = source.tags | tags[i] if faithful[i] else source.tags
    found = TransferredGrasps(
        carried.grasps,
        np.full(k, part),
        np.where(faithful, TRANSFERRED, ADAPTED),
        np.full(k, part_id),
        source.grasp_ids[index],
        carried.turn_deg,
        carried.shift_m,
        np.full((k, 4, 4), np.nan),
        np.full(k, np.nan),
        source.trials[index],
        source.successes[index],
        landed_tags,
        objects(k, source.category),
        np.full(k, np.nan),
    )
    return found.take(keep)


def top_up(
    mesh: trimesh.Trimesh,
    caster: RayCaster,
    checker: CollisionChecker,
    segmentation: Segmentation,
    carried: TransferredGrasps,
    per_part: int,
    wanted: int,
    gripper: Gripper,
    mu: float,
    seed: int,
) -> TransferredGrasps:
    """Robot grasps planned on each query part still short of per_part valid grasps, and on the parts by
    area while the response would hold fewer than `wanted`; each keeps both contacts on its part."""
    counts = np.bincount(carried.query_part, minlength=len(segmentation.parts))
    rng = np.random.default_rng(seed)
    planned: list[TransferredGrasps] = []
    total = int(counts.sum())
    by_area = sorted(segmentation.parts, key=lambda p: -float(mesh.area_faces[p.face_indices].sum()))
    for part in by_area:
        need = max(per_part - int(counts[part.index]), wanted - total, 0)
        if part.n_faces == 0 or need == 0:
            continue
        result = plan_robot_grasps(
            mesh, need, gripper, mu, rng=rng, caster=caster, checker=checker, faces=part.face_indices
        )
        mine = result.grasps.take(assign_grasps(result.grasps.grasps, segmentation.face_labels) == part.index)
        planned.append(TransferredGrasps.planned(mine, part.index))
        total += len(mine)
    return TransferredGrasps.concatenate(planned)
