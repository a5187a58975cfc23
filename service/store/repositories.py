"""Every query of the service. Functions take a Session; the caller owns the transaction."""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sqlalchemy as sa
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session, defer, object_session, selectinload

from gtp import tol
from gtp.grasps import Grasps
from gtp.library import LibraryPart
from gtp.similarity import d2_counts
from gtp.superquadric import Superquadric
from service.app.grippers import gripper_of_label
from service.store import meshpack, packing
from service.store.models import (
    CounterRow,
    GraspBlockRow,
    GraspTagRow,
    ObjectRow,
    OutcomeRow,
    PartRow,
    PartTagRow,
    StoredGrasp,
)

logger = logging.getLogger(__name__)

# Ids per IN (...) list: well under SQLite's bound-parameter limit, however old the SQLite.
_IN_CHUNK = 500
# The parts of an object whose kept mesh has at most this many faces store their points as members of
# the object's seeded surface sample (packing.pack_sampled_points: about 250 bytes in place of 3.4 KB).
# Reading them decodes the kept mesh and draws the sample again, about 1 ms per 1,000 faces the first
# time (then _SAMPLED_CACHE has them); a larger mesh's own bytes dwarf its points', which it keeps.
SAMPLED_POINTS_MAX_FACES = 32_768


@dataclass(frozen=True)
class NewPart:
    """A part to store with its k grasps.

    face_indices   : (f_p,) int faces of the object in this part (stored as the object's face_labels)
    points         : (n_p, 3) float surface sample (its D2 histogram and at most
                     packing.STORED_POINTS of it are stored)
    occupancy      : (N_BYTES,) uint8 packed occupancy bits
    pose           : (k, 4, 4) float mesh_from_gripper poses of the grasps, or None (not stored)
    robust_quality : (k,) float, clearance : (k,) float, or None
    gripper        : the label of the gripper the grasps were planned for (service.app.grippers.gripper_label)
    """

    index: int
    superquadric: Superquadric
    face_indices: np.ndarray
    points: np.ndarray
    occupancy: np.ndarray
    grasps: Grasps
    pose: np.ndarray | None = None
    robust_quality: np.ndarray | None = None
    clearance: np.ndarray | None = None
    gripper: str | None = None


@dataclass(frozen=True)
class StoredGrasps:
    """k stored grasps of one object with their v2 fields; NaN / None where a row predates v2.

    part_ids : (k,) int; ids : (k,) int; pose : (k, 4, 4) float (NaN where not stored)
    robust_quality : (k,) float (NaN where not stored); grippers : k labels (None where not stored)
    """

    part_ids: np.ndarray
    ids: np.ndarray
    grasps: Grasps
    pose: np.ndarray
    robust_quality: np.ndarray
    grippers: list[str | None]

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class OccupancyTable:
    """Every stored part's ranking key: (N,) int part ids, (N,) int object ids, (N, B) uint8 bits."""

    part_ids: np.ndarray
    object_ids: np.ndarray
    bits: np.ndarray


# ---- objects ------------------------------------------------------------------------------------
def find_object_by_sha256(session: Session, sha256: str) -> ObjectRow | None:
    return session.scalars(
        sa.select(ObjectRow).where(ObjectRow.sha256 == sha256).options(_parts_without_blobs())
    ).one_or_none()


def insert_object(
    session: Session,
    *,
    name: str,
    category: str | None,
    sha256: str,
    format: str,
    n_faces: int,
    watertight: bool,
    parts: Sequence[NewPart],
    vertices: np.ndarray | None = None,
    faces: np.ndarray | None = None,
    sampled_with: tuple[int, int] | None = None,
) -> ObjectRow:
    """The new object row with its parts and grasps, flushed (ids assigned) but not committed.

    vertices (v, 3) float and faces (f, 3) int: the cleaned mesh the parts index, stored packed with
    the part of each face (service.store.meshpack, lossless).
    sampled_with: (seed, n) of the surface sample of that mesh the parts' points were drawn from
    (segmentation's), so that points found in it are stored as members of it (still lossless).
    """
    row = ObjectRow(
        name=name, category=category, sha256=sha256, format=format, n_faces=n_faces, watertight=watertight
    )
    session.add(row)
    _attach_parts(session, row, parts, vertices, faces, sampled_with)
    return row


def replace_parts(
    session: Session,
    row: ObjectRow,
    parts: Sequence[NewPart],
    vertices: np.ndarray,
    faces: np.ndarray,
    sampled_with: tuple[int, int] | None = None,
) -> None:
    """The object's parts and grasps replaced by these (cut from its kept mesh, vertices and faces),
    flushed but not committed. The old parts' tags and the old grasps' outcomes and tags go with them;
    the object keeps its id, name and bytes' sha256, and new grasps get new ids."""
    _delete_grasp_knowledge(session, int(row.id))
    row.parts.clear()
    session.flush()  # the old parts (their blocks and tags by ON DELETE CASCADE) go before the new come
    _attach_parts(session, row, parts, vertices, faces, sampled_with)


def grasp_knowledge_count(session: Session, object_id: int) -> int:
    """How many outcomes and grasp tags the object's stored grasps have."""
    total = 0
    for first, last in _id_ranges(session.execute(_grasp_ranges(object_id)).all()):
        for table in (OutcomeRow, GraspTagRow):
            total += (
                session.scalar(
                    sa.select(sa.func.count()).select_from(table).where(table.grasp_id.between(first, last))
                )
                or 0
            )
    return total


def _attach_parts(
    session: Session,
    row: ObjectRow,
    parts: Sequence[NewPart],
    vertices: np.ndarray | None,
    faces: np.ndarray | None,
    sampled_with: tuple[int, int] | None,
) -> None:
    """The parts and their grasp blocks added to the (added) object row, its mesh packed with them."""
    normals, sample = None, None
    if vertices is not None and faces is not None:
        row.mesh = meshpack.pack_mesh(vertices, faces, face_labels_of(len(faces), parts))
        normals = packing.face_normals_of(vertices, faces)
        if sampled_with is not None and len(faces) <= SAMPLED_POINTS_MAX_FACES:
            sample = packing.object_sample(vertices, faces, *sampled_with)
    for part in parts:
        row.parts.append(_part_row(part, sample))
    session.flush()
    # One block of grasps per part, their ids one range handed out for the whole object, in part order.
    first = allocate_grasp_ids(session, sum(len(part.grasps) for part in parts))
    blocks = []
    for part, part_row in zip(parts, row.parts, strict=True):
        if len(part.grasps):
            records = _records(part.grasps, part.pose, part.robust_quality, part.clearance)
            blocks.append(_block_row(part_row.id, first, records, part.gripper, None, normals))
            first += len(records)
    if blocks:
        session.execute(sa.insert(GraspBlockRow), blocks)


def allocate_grasp_ids(session: Session, k: int) -> int:
    """The first of k new grasp ids (a range no other writer gets; ids are never handed out twice)."""
    if k <= 0:
        return 0
    # One UPDATE of the counter row: it locks that row until commit, so concurrent writers queue here.
    last = session.execute(
        sa.update(CounterRow)
        .where(CounterRow.name == "grasps")
        .values(value=CounterRow.value + k)
        .returning(CounterRow.value)
    ).scalar_one_or_none()
    if last is None:
        raise RuntimeError(
            "the database has no grasp id counter; run `gtp db upgrade` to bring it up to date"
        )
    return int(last) - k + 1


def _block_row(
    part_id: int,
    first: int,
    records: np.ndarray,
    part_gripper: str | None,
    own_gripper: str | None,
    face_normals: np.ndarray | None,
) -> dict:
    """The grasp_blocks row of records stored for one part with ids first .. first + k - 1.

    face_normals : (f, 3) float32 of the object's kept mesh (None without one): normals equal to them
    are not stored (packing.pack_block).
    """
    gripper = gripper_of_label(_label(own_gripper, part_gripper))
    depth = None if gripper is None else gripper.centre_depth
    return {
        "first_grasp_id": first,
        "part_id": part_id,
        "n_grasps": len(records),
        "own_gripper": own_gripper,
        "data": packing.pack_block(records, depth, tol.ROLLS, face_normals),
    }


def face_labels_of(n_faces: int, parts: Sequence[NewPart]) -> np.ndarray:
    """(n_faces,) int16 the part index of each face of the object, -1 where no part holds it."""
    labels = np.full(n_faces, -1, dtype=np.int16)
    for part in parts:
        labels[np.asarray(part.face_indices, dtype=np.int64)] = part.index
    return labels


def _part_row(part: NewPart, sample: packing.ObjectSample | None) -> PartRow:
    """The parts table row of a new part (its grasps go in separately); its points named in the object's
    sample where they are all in it."""
    sq = part.superquadric
    points = np.asarray(part.points, dtype=np.float32)
    stored = packing.sample_points(points)
    sampled = None if sample is None else packing.pack_sampled_points(stored, sample)
    return PartRow(
        index=int(part.index),
        e1=float(sq.shape[0]),
        e2=float(sq.shape[1]),
        a1=float(sq.scale[0]),
        a2=float(sq.scale[1]),
        a3=float(sq.scale[2]),
        frame=packing.pack_frame(sq.rotation, sq.translation),
        n_faces=int(len(part.face_indices)),
        n_grasps=len(part.grasps),
        occupancy=np.ascontiguousarray(part.occupancy, dtype=np.uint8).tobytes(),
        points=sampled if sampled is not None else packing.pack_points(stored),
        # Of the sample as stored before (float32), so ranking sees the histogram it always computed.
        shape_distribution=packing.pack_shape_distribution(d2_counts(points)),
        gripper=part.gripper,
    )


def _records(
    g: Grasps, pose: np.ndarray | None, robust_quality: np.ndarray | None, clearance: np.ndarray | None
) -> np.ndarray:
    """(k,) packing.GRASP_RECORD records of k grasps."""
    return packing.pack_grasps(g.contacts, g.normals, g.faces, g.quality, pose, robust_quality, clearance)


def list_objects(session: Session, *, limit: int, offset: int) -> list[ObjectRow]:
    query = sa.select(ObjectRow).order_by(ObjectRow.id).limit(limit).offset(offset)
    return list(session.scalars(query))


def object_digests(session: Session, object_ids: Iterable[int] | None = None) -> list[tuple[int, str]]:
    """(id, sha256) of the objects asked for (None: every stored object), by id."""
    query = sa.select(ObjectRow.id, ObjectRow.sha256).order_by(ObjectRow.id)
    if object_ids is not None:
        query = query.where(ObjectRow.id.in_(list(object_ids)))
    return [(int(i), str(d)) for i, d in session.execute(query).all()]


def get_object(session: Session, object_id: int) -> ObjectRow | None:
    query = sa.select(ObjectRow).where(ObjectRow.id == object_id).options(_parts_without_blobs())
    return session.scalars(query).one_or_none()


def delete_object(session: Session, object_id: int) -> bool:
    """True when the object existed; its parts, grasps (ON DELETE CASCADE) and the grasps' outcomes and
    tags go with it."""
    _delete_grasp_knowledge(session, object_id)
    result = session.execute(sa.delete(ObjectRow).where(ObjectRow.id == object_id))
    return bool(result.rowcount)  # type: ignore[attr-defined]


def _grasp_ranges(object_id: int) -> sa.Select:
    return (
        sa.select(GraspBlockRow.first_grasp_id, GraspBlockRow.n_grasps)
        .join(PartRow, GraspBlockRow.part_id == PartRow.id)
        .where(PartRow.object_id == object_id)
    )


def _delete_grasp_knowledge(session: Session, object_id: int) -> None:
    """The outcomes and tags of the object's stored grasps deleted (they are not foreign keys)."""
    for first, last in _id_ranges(session.execute(_grasp_ranges(object_id)).all()):
        for table in (OutcomeRow, GraspTagRow):
            session.execute(sa.delete(table).where(table.grasp_id.between(first, last)))


def count_rows(session: Session) -> tuple[int, int]:
    """(objects, parts) stored."""
    n_objects = session.scalar(sa.select(sa.func.count()).select_from(ObjectRow)) or 0
    n_parts = session.scalar(sa.select(sa.func.count()).select_from(PartRow)) or 0
    return int(n_objects), int(n_parts)


def object_mesh(session: Session, object_id: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(v, 3) float vertices and (f, 3) int faces of the stored object's cleaned mesh; None when the object
    was stored before its mesh was kept (or does not exist)."""
    stored = stored_mesh(session, object_id)
    if stored is None or stored.vertices is None or stored.faces is None:
        return None
    return stored.vertices, stored.faces


def object_face_labels(session: Session, object_id: int) -> np.ndarray | None:
    """(f,) int the part index of each face of the stored object's cleaned mesh (-1 for none); None when
    the object was stored before its mesh was kept (or does not exist)."""
    stored = stored_mesh(session, object_id)
    return None if stored is None else stored.labels


class FaceNormals:
    """The float32 face normals of objects' kept meshes (packing.face_normals_of), each decoded once, when
    first needed: a block that left its grasps' normals out gets them back from here."""

    def __init__(self, session: Session):
        self._session = session
        self._by_object: dict[int, np.ndarray | None] = {}

    def of_object(self, object_id: int) -> np.ndarray | None:
        """(f, 3) float32 of the object's kept mesh; None when it has none."""
        if object_id not in self._by_object:
            self._by_object[object_id] = packing.kept_face_normals(stored_mesh(self._session, object_id))
        return self._by_object[object_id]

    def of_block(self, object_id: int, value: bytes) -> np.ndarray | None:
        """The face normals a block of the object needs to give back its normals (None: it needs none)."""
        return self.of_object(object_id) if packing.normals_left_out(value) else None


def stored_mesh(session: Session, object_id: int) -> meshpack.StoredMesh | None:
    """The object's kept mesh and face labels as stored (the one decoder of objects.mesh); None when the
    object was stored before its mesh was kept (or does not exist)."""
    value = session.scalar(sa.select(ObjectRow.mesh).where(ObjectRow.id == object_id))
    return None if value is None else meshpack.unpack_mesh(value)


# ---- parts --------------------------------------------------------------------------------------
def list_parts(
    session: Session, *, limit: int, offset: int, category: str | None, after_id: int = 0
) -> list[PartRow]:
    """Parts by id, from after after_id (keyset: an index range, however deep the page)."""
    query = sa.select(PartRow).options(*_blobs_deferred()).where(PartRow.id > after_id).order_by(PartRow.id)
    if category is not None:
        query = query.join(ObjectRow).where(ObjectRow.category == category)
    return list(session.scalars(query.limit(limit).offset(offset)))


def get_part(session: Session, part_id: int) -> PartRow | None:
    """The part with its tags, and its grasps (PartRow.grasps) with theirs."""
    query = (
        sa.select(PartRow)
        .where(PartRow.id == part_id)
        .options(*_blobs_deferred(), selectinload(PartRow.tag_rows))
    )
    row = session.scalars(query).one_or_none()
    if row is not None:
        _load_grasps(session, [row])
    return row


def get_parts_of_object(session: Session, object_id: int) -> list[PartRow]:
    """The object's parts by index (no grasps, no blobs)."""
    query = (
        sa.select(PartRow)
        .where(PartRow.object_id == object_id)
        .options(*_blobs_deferred())
        .order_by(PartRow.index)
    )
    return list(session.scalars(query))


def get_parts_with_grasps(session: Session, part_ids: Sequence[int]) -> dict[int, PartRow]:
    """Stored parts by id, in id order, with their grasps, blobs, points (points_of) and object loaded."""
    if not part_ids:
        return {}
    # In id order: without it Postgres returns rows as they lie on disk, which the deletes and updates
    # before a read change, and every caller that iterates the dict would see another order.
    query = (
        sa.select(PartRow)
        .where(PartRow.id.in_([int(i) for i in part_ids]))
        .options(selectinload(PartRow.object), selectinload(PartRow.tag_rows))
        .order_by(PartRow.id)
    )
    rows = list(session.scalars(query))
    _load_grasps(session, rows)
    points = stored_points(session, {row.id: (row.object_id, row.points) for row in rows})
    for row in rows:
        row.__dict__["_points"] = points[row.id]
    return {row.id: row for row in rows}


def _load_grasps(session: Session, rows: Sequence[PartRow]) -> None:
    """Set PartRow.grasps of the parts: their stored grasps in id order, with tags (two queries)."""
    blocks: dict[int, list[GraspBlockRow]] = {row.id: [] for row in rows}
    for chunk in _chunks(blocks):
        query = sa.select(GraspBlockRow).where(GraspBlockRow.part_id.in_(chunk))
        for block in session.scalars(query.order_by(GraspBlockRow.first_grasp_id)):
            blocks[block.part_id].append(block)
    every = [block for found in blocks.values() for block in found]
    tags = {k: sorted(v) for k, v in _tags_in_blocks(session, every).items()}
    normals = FaceNormals(session)
    for row in rows:
        row.__dict__["_grasps"] = _stored_grasps(row, blocks[row.id], tags, normals)


def _stored_grasps(
    part: PartRow, blocks: Sequence[GraspBlockRow], tags: dict[int, list[str]], normals: FaceNormals
) -> list[StoredGrasp]:
    """The grasps of a part's blocks (in id order) as StoredGrasps with their tags."""
    grasps = []
    for block in blocks:
        gripper = _label(block.own_gripper, part.gripper)
        records = packing.unpack_block(block.data, face_normals=normals.of_block(part.object_id, block.data))
        for grasp_id, record in zip(_ids_of(block).tolist(), records, strict=True):
            grasp_tags = tags.get(grasp_id, [])
            grasps.append(StoredGrasp(grasp_id, part.id, part.object_id, record, gripper, grasp_tags))
    return grasps


def _tags_in_blocks(session: Session, blocks: Sequence[GraspBlockRow]) -> dict[int, frozenset[str]]:
    """The tags of every tagged grasp of the blocks (by id ranges, not a list of every id)."""
    return _grasp_tags(session, (GraspTagRow.grasp_id.between(a, b) for a, b in _id_ranges(blocks)))


def _id_ranges(blocks: Sequence[Any]) -> list[tuple[int, int]]:
    """(first, last) grasp ids of the blocks (rows with first_grasp_id and n_grasps), adjacent ones merged."""
    spans = sorted((int(b.first_grasp_id), int(b.first_grasp_id) + int(b.n_grasps) - 1) for b in blocks)
    merged: list[tuple[int, int]] = []
    for first, last in spans:
        if merged and first == merged[-1][1] + 1:
            merged[-1] = (merged[-1][0], last)
        else:
            merged.append((first, last))
    return merged


def source_parts(session: Session, part_ids: Iterable[int]) -> dict[int, LibraryPart]:
    """The stored parts asked for, with their grasps, outcomes and tags, by id (absent: deleted).

    Plain column queries, no ORM objects: transfer reads hundreds of grasps per request.
    """
    wanted = sorted({int(i) for i in part_ids})
    if not wanted:
        return {}
    db = session.connection()
    parts = db.execute(
        sa.select(
            PartRow.id, PartRow.object_id, PartRow.e1, PartRow.e2, PartRow.a1, PartRow.a2, PartRow.a3,
            PartRow.frame, PartRow.points, PartRow.shape_distribution, ObjectRow.name, ObjectRow.category,
        )
        .join(ObjectRow, PartRow.object_id == ObjectRow.id)
        .where(PartRow.id.in_(wanted))
    ).all()  # fmt: skip
    part_tags: dict[int, list[str]] = {}
    for part_id, tag in db.execute(
        sa.select(PartTagRow.part_id, PartTagRow.tag)
        .where(PartTagRow.part_id.in_(wanted))
        .order_by(PartTagRow.tag)
    ):
        part_tags.setdefault(int(part_id), []).append(tag)
    blocks: dict[int, list[Any]] = {}
    for block in db.execute(
        sa.select(
            GraspBlockRow.first_grasp_id, GraspBlockRow.n_grasps, GraspBlockRow.part_id, GraspBlockRow.data
        )
        .where(GraspBlockRow.part_id.in_(wanted))
        .order_by(GraspBlockRow.part_id, GraspBlockRow.first_grasp_id)
    ):
        blocks.setdefault(int(block.part_id), []).append(block)
    every = [b for found in blocks.values() for b in found]
    counts, tags = _outcomes_in_blocks(session, every), _tags_in_blocks(session, every)
    points = stored_points(session, {int(p.id): (int(p.object_id), p.points) for p in parts})
    return {
        int(p.id): _source_part(p, blocks.get(int(p.id), []), part_tags, counts, tags, points) for p in parts
    }


def _source_part(
    p: Any,
    blocks: list[Any],
    part_tags: dict[int, list[str]],
    counts: dict[int, tuple[int, int]],
    tags: dict[int, frozenset[str]],
    points: dict[int, np.ndarray],
) -> LibraryPart:
    ids = np.concatenate([_ids_of(b) for b in blocks]) if blocks else np.zeros(0, dtype=np.int64)
    # Transfer reads contacts, normals, faces and quality: the poses are not recomputed.
    records = [packing.unpack_block(b.data, poses=False) for b in blocks]
    stored = _grasps_of(np.concatenate(records)) if blocks else Grasps.empty()
    tried = np.array([counts.get(int(i), (0, 0)) for i in ids], dtype=np.int64).reshape(-1, 2)
    grasp_tags = np.empty(len(ids), dtype=object)
    for i, g in enumerate(ids.tolist()):
        grasp_tags[i] = tags.get(g, frozenset())
    # The row has the part columns the readers of a PartRow use.
    return LibraryPart(
        superquadric_of(p), stored, ids, int(p.object_id), p.name, points[int(p.id)],
        shape_distribution_of(p), p.category, frozenset(part_tags.get(int(p.id), [])), grasp_tags,
        tried[:, 0], tried[:, 1],
    )  # fmt: skip


def max_part_id(session: Session) -> int:
    """The largest part id stored, 0 when there is none (an index probe, not a scan)."""
    return int(session.execute(sa.select(sa.func.max(PartRow.id))).scalar() or 0)


def load_occupancy(
    session: Session, n_bytes: int, *, after_id: int = 0, skip: np.ndarray | None = None
) -> OccupancyTable:
    """The ranking key of every part with an id above after_id, except those in skip, by part id."""
    # Through the connection: plain rows, without the ORM's per-row work (seconds at 10^6 parts).
    rows = (
        session.connection()
        .execute(
            sa.select(PartRow.id, PartRow.object_id, PartRow.occupancy)
            .where(PartRow.id > after_id)
            .order_by(PartRow.id)
        )
        .all()
    )
    if skip is not None and len(skip):
        known = set(skip.tolist())
        rows = [r for r in rows if r.id not in known]
    # One join of the blobs and one frombuffer: a copy per row costs seconds at 10^6 parts.
    bits = np.frombuffer(b"".join([r.occupancy for r in rows]), dtype=np.uint8).reshape(-1, n_bytes)
    return OccupancyTable(
        part_ids=np.fromiter((r.id for r in rows), dtype=np.int64, count=len(rows)),
        object_ids=np.fromiter((r.object_id for r in rows), dtype=np.int64, count=len(rows)),
        bits=bits,
    )


# ---- grasps and what is known of them ------------------------------------------------------------
def _block_of(session: Session, grasp_id: int) -> GraspBlockRow | None:
    """The block that holds the grasp id, None when no stored grasp has it (an index probe)."""
    block = session.scalars(
        sa.select(GraspBlockRow)
        .where(GraspBlockRow.first_grasp_id <= grasp_id)
        .order_by(GraspBlockRow.first_grasp_id.desc())
        .limit(1)
    ).one_or_none()
    if block is None or grasp_id >= block.first_grasp_id + block.n_grasps:
        return None
    return block


def get_grasp(session: Session, grasp_id: int) -> StoredGrasp | None:
    """One stored grasp with its tags, part and object."""
    block = _block_of(session, grasp_id)
    if block is None:
        return None
    part = session.scalars(
        sa.select(PartRow).where(PartRow.id == block.part_id).options(*_blobs_deferred())
    ).one()
    face_normals = FaceNormals(session).of_block(part.object_id, block.data)
    record = packing.unpack_block(block.data, face_normals=face_normals)[grasp_id - block.first_grasp_id]
    gripper = _label(block.own_gripper, part.gripper)
    tags = sorted(tags_of_grasps(session, [grasp_id]).get(grasp_id, frozenset()))
    return StoredGrasp(grasp_id, part.id, part.object_id, record, gripper, tags)


def add_grasps(
    session: Session,
    part_ids: Sequence[int],
    grasps: Grasps,
    pose: np.ndarray,
    robust_quality: np.ndarray,
    gripper: str | None,
) -> list[int]:
    """Ids of k new grasps, in order: (k,) part ids, k Grasps, (k, 4, 4) poses, (k,) robust quality.

    One new block per part; each part's n_grasps grows by the grasps added to it.
    """
    k = len(part_ids)
    if k == 0:
        return []
    records = _records(grasps, pose, robust_quality, None)
    parts = np.asarray(part_ids, dtype=np.int64)
    # The gripper label is the part's; a block keeps its own only where it differs (an import for
    # another gripper than the part's grasps were planned for).
    asked = sorted(set(parts.tolist()))
    planned_for = {
        int(r.id): (r.gripper, int(r.object_id))
        for r in session.execute(
            sa.select(PartRow.id, PartRow.gripper, PartRow.object_id).where(PartRow.id.in_(asked))
        )
    }
    normals = FaceNormals(session)
    first = allocate_grasp_ids(session, k)
    ids = np.zeros(k, dtype=np.int64)
    blocks = []
    for part_id in asked:
        mine = np.flatnonzero(parts == part_id)  # input order within the part
        ids[mine] = first + np.arange(len(mine))
        part_gripper, object_id = planned_for.get(part_id, (None, None))
        own = None if part_gripper == gripper else gripper
        face_normals = None if object_id is None else normals.of_object(object_id)
        blocks.append(_block_row(part_id, first, records[mine], part_gripper, own, face_normals))
        first += len(mine)
        session.execute(
            sa.update(PartRow).where(PartRow.id == part_id).values(n_grasps=PartRow.n_grasps + len(mine))
        )
    session.execute(sa.insert(GraspBlockRow), blocks)
    return ids.tolist()


def add_outcomes(
    session: Session,
    grasp_ids: Sequence[int],
    successes: Sequence[bool],
    source: str,
    note: str | None = None,
) -> int:
    """How many outcomes were added: one trial of each grasp id (repeats allowed), all from one source."""
    if len(grasp_ids) != len(successes):
        raise ValueError(f"{len(grasp_ids)} grasp ids but {len(successes)} successes; give one per grasp")
    rows = [
        {"grasp_id": int(g), "success": bool(s), "source": source, "note": note}
        for g, s in zip(grasp_ids, successes, strict=True)
    ]
    if rows:
        session.execute(sa.insert(OutcomeRow), rows)
    return len(rows)


def outcome_counts(session: Session, grasp_ids: Iterable[int]) -> dict[int, tuple[int, int]]:
    """(trials, successes) per grasp id asked for; grasps never tried are absent."""
    wheres = (OutcomeRow.grasp_id.in_(chunk) for chunk in _chunks(grasp_ids))
    return _count_outcomes(session, wheres)


def _outcomes_in_blocks(session: Session, blocks: Sequence[Any]) -> dict[int, tuple[int, int]]:
    """(trials, successes) of every tried grasp of the blocks (by id ranges, not a list of every id)."""
    wheres = (OutcomeRow.grasp_id.between(first, last) for first, last in _id_ranges(blocks))
    return _count_outcomes(session, wheres)


def _count_outcomes(session: Session, wheres: Iterable[Any]) -> dict[int, tuple[int, int]]:
    """(trials, successes) per grasp id of the outcomes each condition selects, one query per condition."""
    counts: dict[int, tuple[int, int]] = {}
    for where in wheres:
        query = (
            sa.select(
                OutcomeRow.grasp_id,
                sa.func.count(),
                sa.func.sum(sa.case((OutcomeRow.success, 1), else_=0)),
            )
            .where(where)
            .group_by(OutcomeRow.grasp_id)
        )
        for grasp_id, trials, successes in session.execute(query):
            counts[int(grasp_id)] = (int(trials), int(successes or 0))
    return counts


@dataclass(frozen=True)
class TriedGrasps:
    """The stored grasps of one object and gripper that have outcomes, with them: (k,) ids, k Grasps,
    (k, 4, 4) poses, (k,) robust quality and (k,) trials and successes."""

    object_id: int
    gripper: Any  # gtp.gripper.Gripper
    ids: np.ndarray
    grasps: Grasps
    pose: np.ndarray
    robust_quality: np.ndarray
    trials: np.ndarray
    successes: np.ndarray


def knowledge_version(session: Session) -> tuple[int, int]:
    """(largest outcome id, largest object id): changes when an outcome or an object is added."""
    outcome = session.scalar(sa.select(sa.func.max(OutcomeRow.id))) or 0
    obj = session.scalar(sa.select(sa.func.max(ObjectRow.id))) or 0
    return int(outcome), int(obj)


def tried_grasps(session: Session) -> list[TriedGrasps]:
    """Every posed stored grasp with outcomes, by object and gripper (grasps without a pose or gripper,
    stored before v2, are left out)."""
    tried = sa.exists().where(
        OutcomeRow.grasp_id.between(
            GraspBlockRow.first_grasp_id, GraspBlockRow.first_grasp_id + GraspBlockRow.n_grasps - 1
        )
    )
    blocks = session.execute(
        sa.select(GraspBlockRow.first_grasp_id, GraspBlockRow.n_grasps, GraspBlockRow.own_gripper,
                  GraspBlockRow.data, PartRow.gripper, PartRow.object_id)
        .join(PartRow, GraspBlockRow.part_id == PartRow.id)
        .where(tried)
        .order_by(PartRow.object_id, GraspBlockRow.first_grasp_id)
    ).all()  # fmt: skip
    counts = _outcomes_in_blocks(session, blocks)
    groups: dict[tuple[int, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    for b in blocks:
        label = _label(b.own_gripper, b.gripper)
        if label is None:
            continue
        ids = _ids_of(b)
        keep = np.array([int(i) in counts for i in ids.tolist()], dtype=bool)
        groups.setdefault((int(b.object_id), label), []).append(
            (ids[keep], packing.unpack_block(b.data)[keep])
        )
    out = []
    for (object_id, label), found in groups.items():
        ids = np.concatenate([i for i, _ in found])
        records = np.concatenate([r for _, r in found])
        pose = packing.poses_of(records)
        posed = ~np.isnan(pose).any(axis=(1, 2))
        tried_counts = np.array([counts[int(i)] for i in ids[posed]], dtype=np.int64).reshape(-1, 2)
        out.append(
            TriedGrasps(
                object_id, gripper_of_label(label), ids[posed], _grasps_of(records[posed]), pose[posed],
                packing.decimals_of(records["robust_quality"][posed]), tried_counts[:, 0], tried_counts[:, 1],
            )
        )  # fmt: skip
    return out


def grasp_exists(session: Session, grasp_id: int) -> bool:
    return _block_of(session, grasp_id) is not None


# ---- tags ---------------------------------------------------------------------------------------
def tag_part(session: Session, part_id: int, tags: Sequence[str], *, replace: bool) -> list[str] | None:
    """The part's tags after adding (or, with replace, setting) these; None when there is no such part."""
    if session.scalar(sa.select(PartRow.id).where(PartRow.id == part_id)) is None:
        return None
    return _tag(session, PartTagRow, PartTagRow.part_id, "part_id", part_id, tags, replace)


def tag_grasp(session: Session, grasp_id: int, tags: Sequence[str], *, replace: bool) -> list[str] | None:
    """The grasp's tags after adding (or, with replace, setting) these; None when there is no such grasp."""
    if not grasp_exists(session, grasp_id):
        return None
    return _tag(session, GraspTagRow, GraspTagRow.grasp_id, "grasp_id", grasp_id, tags, replace)


def _tag(
    session: Session,
    table: type[PartTagRow] | type[GraspTagRow],
    key: Any,  # the tag table's id column
    name: str,
    row_id: int,
    tags: Sequence[str],
    replace: bool,
) -> list[str]:
    """The row's tags, sorted, after the write; a repeated tag (even a concurrent one) is kept once."""
    if replace:
        session.execute(sa.delete(table).where(key == row_id))
    if tags:
        insert = postgresql.insert if session.get_bind().dialect.name == "postgresql" else sqlite.insert
        rows = [{name: row_id, "tag": t} for t in sorted(set(tags))]
        session.execute(insert(table).on_conflict_do_nothing(), rows)
    return list(session.scalars(sa.select(table.tag).where(key == row_id).order_by(table.tag)))


def tags_of_grasps(session: Session, grasp_ids: Iterable[int]) -> dict[int, frozenset[str]]:
    """The tags of each grasp asked for; untagged grasps are absent."""
    return _grasp_tags(session, (GraspTagRow.grasp_id.in_(chunk) for chunk in _chunks(grasp_ids)))


def _grasp_tags(session: Session, wheres: Iterable[Any]) -> dict[int, frozenset[str]]:
    """The tags per grasp id of the grasp tags each condition selects, one query per condition."""
    found: dict[int, set[str]] = {}
    for where in wheres:
        query = sa.select(GraspTagRow.grasp_id, GraspTagRow.tag).where(where)
        for grasp_id, tag in session.execute(query):
            found.setdefault(int(grasp_id), set()).add(tag)
    return {k: frozenset(v) for k, v in found.items()}


def tags_of(row: PartRow | StoredGrasp) -> list[str]:
    """A loaded part's or grasp's tags, sorted."""
    if isinstance(row, StoredGrasp):
        return list(row.tags)
    return [t.tag for t in row.tag_rows]


def _chunks(ids: Iterable[int]) -> Iterator[list[int]]:
    unique = sorted({int(i) for i in ids})
    for start in range(0, len(unique), _IN_CHUNK):
        yield unique[start : start + _IN_CHUNK]


# ---- rows to values -----------------------------------------------------------------------------
def superquadric_of(row: PartRow) -> Superquadric:
    rotation, translation = packing.unpack_frame(row.frame)
    shape = np.array([row.e1, row.e2], dtype=np.float64)
    scale = np.array([row.a1, row.a2, row.a3], dtype=np.float64)
    return Superquadric(shape, scale, rotation, translation)


def grasps_of(row: PartRow) -> tuple[Grasps, np.ndarray]:
    """The part's stored grasps (as loaded: PartRow.grasps) and (k,) int their ids."""
    if not row.grasps:
        return Grasps.empty(), np.zeros(0, dtype=np.int64)
    records = np.array([g.record for g in row.grasps], dtype=packing.GRASP_RECORD)
    return _grasps_of(records), np.array([g.id for g in row.grasps], dtype=np.int64)


def _grasps_of(records: np.ndarray) -> Grasps:
    return Grasps(
        contacts=records["contacts"].astype(np.float64),
        normals=packing.decimals_of(records["normals"]),
        quality=records["quality"].astype(np.float64),
        faces=records["faces"].astype(np.int64),
    )


def _ids_of(block: Any) -> np.ndarray:
    """(n_grasps,) int the grasp ids of a block (a row with first_grasp_id and n_grasps)."""
    return np.arange(block.first_grasp_id, block.first_grasp_id + block.n_grasps, dtype=np.int64)


def object_grasps(session: Session, object_id: int) -> StoredGrasps:
    """Every stored grasp of the object's parts, by part index then grasp id."""
    query = (
        sa.select(GraspBlockRow.first_grasp_id, GraspBlockRow.n_grasps, GraspBlockRow.part_id,
                  GraspBlockRow.own_gripper, GraspBlockRow.data, PartRow.gripper)
        .join(PartRow, GraspBlockRow.part_id == PartRow.id)
        .where(PartRow.object_id == object_id)
        .order_by(PartRow.index, GraspBlockRow.first_grasp_id)
    )  # fmt: skip
    blocks = session.execute(query).all()
    if not blocks:
        empty = np.zeros(0, dtype=np.int64)
        return StoredGrasps(empty, empty, Grasps.empty(), np.zeros((0, 4, 4)), np.zeros(0), [])
    normals = FaceNormals(session)
    records = np.concatenate(
        [packing.unpack_block(b.data, face_normals=normals.of_block(object_id, b.data)) for b in blocks]
    )
    return StoredGrasps(
        part_ids=np.concatenate([np.full(b.n_grasps, b.part_id, dtype=np.int64) for b in blocks]),
        ids=np.concatenate([_ids_of(b) for b in blocks]),
        grasps=_grasps_of(records),
        pose=packing.poses_of(records),
        robust_quality=packing.decimals_of(records["robust_quality"]),
        grippers=[_label(b.own_gripper, b.gripper) for b in blocks for _ in range(b.n_grasps)],
    )


def _label(own_gripper: str | None, part_gripper: str | None) -> str | None:
    """The gripper label of a block's grasps: the block's own, else its part's."""
    return own_gripper if own_gripper is not None else part_gripper


def points_of(row: PartRow) -> np.ndarray:
    """(n_p, 3) float stored surface sample of the part (n_p <= packing.STORED_POINTS); a row whose
    points are named in its object's sample, unless get_parts_with_grasps loaded them, reads the
    object's mesh through the row's session."""
    if "_points" in row.__dict__:
        return np.array(row.__dict__["_points"])
    if packing.sampled_by(row.points) is None:
        return packing.unpack_points(row.points).astype(np.float64)
    session = object_session(row)
    if session is None:
        raise ValueError(
            f"part {row.id}: its points are read from its object's mesh, and the row has no session"
        )
    return stored_points(session, {int(row.id): (int(row.object_id), row.points)})[int(row.id)]


def stored_points(session: Session, values: dict[int, tuple[int, bytes]]) -> dict[int, np.ndarray]:
    """(n_p, 3) float stored surface sample of each part, by part id, of its (object id, points value).

    Points named in their object's sample are drawn from its kept mesh once per object and sample (and
    kept in _SAMPLED_CACHE); the others are decoded from the value.
    """
    found: dict[int, np.ndarray] = {}
    wanted: dict[tuple[int, int, int], list[int]] = {}
    for part_id, (object_id, value) in values.items():
        by = packing.sampled_by(value)
        if by is None:
            found[part_id] = packing.unpack_points(value)
        elif (cached := _SAMPLED_CACHE.get(value)) is not None:
            found[part_id] = cached
        else:
            wanted.setdefault((object_id, *by), []).append(part_id)
    for (object_id, seed, n), part_ids in wanted.items():
        mesh = stored_mesh(session, object_id)
        if mesh is None or mesh.vertices is None or mesh.faces is None:
            raise LookupError(f"object {object_id}: its parts' points are named in a mesh it does not have")
        sample = packing.object_sample(mesh.vertices, mesh.faces, seed, n)
        for part_id in part_ids:
            value = values[part_id][1]
            points, exact = packing.unpack_sampled_points(value, sample)
            if not exact:
                logger.warning(
                    "part %d: its points drawn again from object %d's mesh differ from those stored (a "
                    "numerical library changed?); transfers from it use the new draw",
                    part_id,
                    object_id,
                )
            _SAMPLED_CACHE.put(value, points)
            found[part_id] = points
    return {part_id: found[part_id].astype(np.float64) for part_id in values}


class _SampledCache:
    """Points of sampled parts.points values, by value (a value names its points exactly, whichever part
    or database it is of), the most recently used kept."""

    def __init__(self, size: int):
        self._size = size
        self._points: OrderedDict[bytes, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, value: bytes) -> np.ndarray | None:
        with self._lock:
            points = self._points.get(value)
            if points is not None:
                self._points.move_to_end(value)
            return points

    def put(self, value: bytes, points: np.ndarray) -> None:
        points.flags.writeable = False
        with self._lock:
            self._points[value] = points
            self._points.move_to_end(value)
            while len(self._points) > self._size:
                self._points.popitem(last=False)


# 4,096 parts' points: about 20 MB at most (4.8 KB each).
_SAMPLED_CACHE = _SampledCache(4096)


def shape_distribution_of(row: PartRow) -> np.ndarray:
    """(D2_BINS,) float the part's D2 histogram (gtp.similarity.shape_distribution), stored at insert."""
    return packing.unpack_shape_distribution(row.shape_distribution)


def _blobs_deferred() -> tuple:
    return defer(PartRow.points), defer(PartRow.occupancy), defer(PartRow.shape_distribution)


def _parts_without_blobs():  # type: ignore[no-untyped-def]
    return selectinload(ObjectRow.parts).options(*_blobs_deferred())
