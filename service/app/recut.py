"""Cutting stored objects again: the current segmentation on their kept meshes, parts and grasps replaced
where the cut changed (`gtp recut`)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import trimesh

from gtp.catalog import demo_catalog
from gtp.segmentation import SegmentParams
from service.app.grippers import gripper_of_label, resolve_gripper
from service.app.usecases import (
    Service,
    _planned_parts,
    _tag_demo_parts,
    export_ply,
    read_mesh,
    segment,
    sha256_of,
)
from service.errors import NotFound
from service.store import packing, repositories

if TYPE_CHECKING:
    from gtp.gripper import Gripper

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Recut:
    """What `recut_object` did to one object: state is "recut", "unchanged" (its stored parts are the
    ones segmentation cuts now), "kept" (its grasps carry outcomes or tags, and force was not given) or
    "no mesh" (stored before meshes were kept: nothing to cut); parts before and after."""

    object_id: int
    name: str
    state: str
    parts_before: int
    parts_after: int


def recut_object(
    service: Service,
    object_id: int,
    *,
    grasps_per_part: int,
    mu: float,
    gripper: Gripper | str | None = None,
    force: bool = False,
    dry_run: bool = False,
    part_tags_follow: bool = False,
) -> Recut:
    """Cut a stored object again from its kept mesh with the current segmentation and, where the parts
    differ from the stored ones, replace its parts and grasps (planned afresh, as when it was stored).

    The object keeps its id, name and sha256; its new grasps get new ids. The outcomes and tags of its
    old grasps and the tags of its old parts cannot follow a new cut: an object that has any is kept as
    it is unless force. gripper: None plans for the gripper its grasps were stored for.
    part_tags_follow: its part tags are not counted (the caller tags the new parts, as for the demo
    catalog's generated ones).
    """
    with service.db.read() as session:
        row = repositories.get_object(session, object_id)
        if row is None:
            raise NotFound(f"there is no object {object_id}; GET /objects lists the stored ones")
        stored = repositories.stored_mesh(session, object_id)
        labels_of = [p.gripper for p in row.parts]
        knowledge = repositories.grasp_knowledge_count(session, object_id)
        if not part_tags_follow:
            knowledge += sum(len(repositories.tags_of(p)) for p in row.parts)
    before = len(labels_of)
    if stored is None or stored.vertices is None or stored.faces is None:
        return Recut(object_id, row.name, "no mesh", before, before)
    mesh = trimesh.Trimesh(vertices=stored.vertices, faces=stored.faces, process=False, validate=False)
    segmentation = segment(service, mesh)
    after = len(segmentation.parts)
    if stored.labels is not None and np.array_equal(segmentation.face_labels, stored.labels):
        return Recut(object_id, row.name, "unchanged", before, after)
    if knowledge and not force:
        return Recut(object_id, row.name, "kept", before, after)
    if dry_run:
        return Recut(object_id, row.name, "recut", before, after)
    if gripper is None:
        gripper = gripper_of_label(next((g for g in labels_of if g is not None), None))
    planned = _planned_parts(service, mesh, segmentation, grasps_per_part, resolve_gripper(gripper), mu)
    with service.db.write() as session:
        target = repositories.get_object(session, object_id)
        if target is None:
            raise NotFound(f"object {object_id} was deleted while it was being cut again")
        repositories.replace_parts(
            session, target, planned, stored.vertices, stored.faces,
            (packing.SURFACE_SAMPLE_SEED, SegmentParams().n_samples),
        )  # fmt: skip
    service.index.forget_object(object_id)
    log.info("object %d %r cut again: %d parts, were %d", object_id, row.name, after, before)
    return Recut(object_id, row.name, "recut", before, after)


def recut_stored(
    service: Service,
    object_ids: Sequence[int] | None = None,
    *,
    grasps_per_part: int,
    mu: float,
    gripper: Gripper | str | None = None,
    force: bool = False,
    dry_run: bool = False,
) -> list[Recut]:
    """recut_object of each object asked for (None: every stored object), in id order. The demo
    catalog's objects (the same bytes `gtp demo` stores) get their generated part names as tags again."""
    with service.db.read() as session:
        rows = repositories.object_digests(session, object_ids)
    demo = {sha256_of(export_ply(item.mesh)): item for item in demo_catalog()}
    done = []
    for object_id, sha256 in rows:
        item = demo.get(sha256)
        result = recut_object(
            service, object_id, grasps_per_part=grasps_per_part, mu=mu, gripper=gripper,
            force=force, dry_run=dry_run, part_tags_follow=item is not None,
        )  # fmt: skip
        if item is not None and result.state == "recut" and not dry_run:
            _tag_demo_parts(service, object_id, item, read_mesh(service, export_ply(item.mesh), "ply"))
        done.append(result)
    return done
