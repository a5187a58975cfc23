"""What the service does, independent of HTTP: store, look up, segment, plan and transfer.

Routes and the CLI call these; `gtp eval` calls `transfer_mesh` with the same code path as
POST /transfer.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import PurePath
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from sqlalchemy.exc import IntegrityError

from gtp.meshio import LoadedMesh, MeshError, UnsupportedFormat, load_mesh, normalise_format
from service.errors import InvalidInput, InvalidMesh, NotFound, PayloadTooLarge, UnsupportedMediaType
from service.ranking import PartIndex
from service.settings import Settings
from service.store import Database, repositories
from service.store.models import ObjectRow, PartRow

if TYPE_CHECKING:
    from gtp.grasps import Grasps, PlanResult
    from gtp.segmentation import Part, Segmentation
    from gtp.superquadric import Superquadric
    from gtp.transfer import PartAlignment

log = logging.getLogger("gtp.service")

# Grasps planned directly on a query part that nothing stored matched.
PLANNED_PER_PART = 32


@dataclass
class Service:
    """The settings, the database and the in-memory ranking keys: what every use-case needs."""

    settings: Settings
    db: Database
    index: PartIndex

    @classmethod
    def from_settings(cls, settings: Settings | None = None) -> Service:
        from gtp.similarity import N_BYTES

        settings = settings or Settings()
        db = Database(settings.database_url, busy_timeout_ms=settings.sqlite_busy_timeout_ms)
        return cls(settings=settings, db=db, index=PartIndex(N_BYTES))

    def close(self) -> None:
        self.db.dispose()


# ---- reading meshes -----------------------------------------------------------------------------
def mesh_format(filename: str | None, explicit: str | None) -> str:
    """The format of an upload: the explicit field if given, else the file name's extension."""
    candidate = explicit if explicit else (PurePath(filename).suffix if filename else "")
    try:
        return normalise_format(candidate)
    except UnsupportedFormat as error:
        raise UnsupportedMediaType(str(error)) from error


def read_mesh(service: Service, data: bytes, file_format: str) -> LoadedMesh:
    """The cleaned mesh in the uploaded bytes, or a 4xx error saying what to change."""
    limit = service.settings.max_upload_bytes
    if len(data) > limit:
        raise PayloadTooLarge(
            f"the upload is {len(data)} bytes, over the limit of {limit}; send a smaller mesh"
        )
    try:
        return load_mesh(data, file_format, max_faces=service.settings.max_faces)
    except UnsupportedFormat as error:
        raise UnsupportedMediaType(str(error)) from error
    except MeshError as error:
        raise InvalidMesh(str(error)) from error


# ---- segmentation and direct planning -----------------------------------------------------------
def segment(service: Service, mesh: trimesh.Trimesh) -> Segmentation:
    """The mesh's parts, seeded by the service's seed."""
    from gtp.segmentation import segment_mesh

    return segment_mesh(mesh, seed=service.settings.seed)


def plan(service: Service, mesh: trimesh.Trimesh, n: int, *, gripper_width: float, mu: float) -> PlanResult:
    """PlanResult of direct planning of n grasps on the whole mesh."""
    from gtp.grasps import plan_grasps

    rng = np.random.default_rng(service.settings.seed)
    return plan_grasps(mesh, n, gripper_width=gripper_width, mu=mu, rng=rng)


# ---- objects and parts --------------------------------------------------------------------------
@dataclass(frozen=True)
class StoredObject:
    """An object row with its parts; `created` is False when the same bytes were already stored."""

    row: ObjectRow
    created: bool


def store_object(
    service: Service,
    data: bytes,
    loaded: LoadedMesh,
    *,
    name: str,
    category: str | None,
    grasps_per_part: int,
    gripper_width: float,
    mu: float,
) -> StoredObject:
    """Segment the mesh, plan grasps per part and store it all in one transaction.

    The same bytes again give the stored object back. The expensive work runs outside the write
    lock; the write re-checks the sha256 under the lock (SQLite) or relies on the unique index (Postgres).
    """
    from gtp.grasps import plan_part_grasps
    from gtp.similarity import occupancy_bits

    sha256 = hashlib.sha256(data).hexdigest()
    with service.db.read() as session:
        existing = repositories.find_object_by_sha256(session, sha256)
    if existing is not None:
        return StoredObject(existing, created=False)

    mesh = loaded.mesh
    segmentation = segment(service, mesh)
    rng = np.random.default_rng(service.settings.seed)
    per_part = plan_part_grasps(
        mesh, segmentation.face_labels, grasps_per_part, gripper_width=gripper_width, mu=mu, rng=rng
    )
    new_parts = [
        repositories.NewPart(
            index=part.index,
            superquadric=part.superquadric,
            face_indices=part.face_indices,
            points=part.points,
            occupancy=occupancy_bits(part.superquadric),
            grasps=per_part[part.index],
        )
        for part in segmentation.parts
    ]
    try:
        with service.db.write() as session:
            existing = repositories.find_object_by_sha256(session, sha256)
            if existing is not None:
                return StoredObject(existing, created=False)
            row = repositories.insert_object(
                session,
                name=name,
                category=category,
                sha256=sha256,
                format=loaded.format,
                n_faces=len(mesh.faces),
                watertight=loaded.watertight,
                parts=new_parts,
            )
    except IntegrityError:
        # Postgres: a concurrent request stored the same bytes first; its object is the answer.
        with service.db.read() as session:
            existing = repositories.find_object_by_sha256(session, sha256)
        if existing is None:
            raise
        return StoredObject(existing, created=False)
    service.index.invalidate()
    log.debug("stored object %d %r: %d parts", row.id, name, len(new_parts))
    return StoredObject(row, created=True)


def list_objects(service: Service, *, limit: int, offset: int) -> list[ObjectRow]:
    with service.db.read() as session:
        return repositories.list_objects(session, limit=limit, offset=offset)


def get_object(service: Service, object_id: int) -> ObjectRow:
    with service.db.read() as session:
        row = repositories.get_object(session, object_id)
    if row is None:
        raise NotFound(f"there is no object {object_id}; GET /objects lists the stored ones")
    return row


def delete_object(service: Service, object_id: int) -> None:
    with service.db.write() as session:
        deleted = repositories.delete_object(session, object_id)
    if not deleted:
        raise NotFound(f"there is no object {object_id}; GET /objects lists the stored ones")
    service.index.invalidate()


def list_parts(service: Service, *, limit: int, offset: int, category: str | None) -> list[PartRow]:
    with service.db.read() as session:
        return repositories.list_parts(session, limit=limit, offset=offset, category=category)


def get_part(service: Service, part_id: int) -> PartRow:
    with service.db.read() as session:
        row = repositories.get_part(session, part_id)
    if row is None:
        raise NotFound(f"there is no part {part_id}; GET /parts lists the stored ones")
    return row


def health(service: Service) -> dict[str, object]:
    with service.db.read() as session:
        n_objects, n_parts = repositories.count_rows(session)
    return {"status": "ok", "database": service.db.kind, "objects": n_objects, "parts": n_parts}


# ---- transfer -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Match:
    """A stored part ranked for a query part.

    distance: 0 for the same normalised solid; the study's volume difference (in [0, 1]) for method
    'paper', gtp's combined distance (volume difference + size and surface-shape terms) for 'gtp'.
    """

    part_id: int
    object_id: int
    object_name: str
    distance: float


@dataclass(frozen=True)
class TransferOutcome:
    """Grasps for a query mesh, carried over from stored parts or planned where nothing matched.

    segmentation    : the query's parts
    matches         : per query part, its ranked stored parts
    grasps          : k valid grasps, best quality first
    query_part      : (k,) int query part index of each grasp
    transferred     : (k,) bool, True when carried over from a stored grasp
    source_part_id  : (k,) int stored part id, -1 for planned grasps
    source_grasp_id : (k,) int stored grasp id, -1 for planned grasps
    attempted       : stored grasps carried over; valid: those that came out valid
    """

    segmentation: Segmentation
    matches: list[list[Match]]
    grasps: Grasps
    query_part: np.ndarray
    transferred: np.ndarray
    source_part_id: np.ndarray
    source_grasp_id: np.ndarray
    attempted: int
    valid: int
    timing_ms: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class _StoredPart:
    superquadric: Superquadric
    grasps: Grasps
    grasp_ids: np.ndarray
    object_id: int
    object_name: str
    points: np.ndarray


def _rerank(
    part: Part, ranked: list[tuple[int, float]], stored: dict[int, _StoredPart], top_k: int
) -> list[tuple[int, float, PartAlignment]]:
    """gtp's top_k of a shortlist: combined distance (volume difference, size, proportions, surface
    shape), then how well each candidate's surface overlays the query part once aligned."""
    from gtp.similarity import combined_distance, shape_distribution
    from gtp.transfer import rank_by_alignment

    present = [(i, d) for i, d in ranked if i in stored]
    if not present:
        return []
    ids = np.array([i for i, _ in present], dtype=np.int64)
    combined = combined_distance(
        np.array([d for _, d in present]),
        part.superquadric,
        [stored[i].superquadric for i in ids],
        shape_distribution(part.points),
        np.stack([shape_distribution(stored[i].points) for i in ids]),
    )
    order = np.lexsort((ids, combined))
    sources = [(stored[int(ids[j])].superquadric, stored[int(ids[j])].points) for j in order]
    chosen = rank_by_alignment(part.superquadric, part.points, sources, combined[order], top_k)
    return [(int(ids[order[index]]), score, alignment) for index, score, alignment in chosen]


def transfer_mesh(
    service: Service,
    mesh: trimesh.Trimesh,
    *,
    top_k: int = 3,
    max_grasps: int = 100,
    gripper_width: float = 0.085,
    mu: float = 0.5,
    exclude_object_ids: Iterable[int] = (),
    method: str = "gtp",
    seed: int | None = None,
) -> TransferOutcome:
    """Grasps for the mesh from the stored parts most similar to each of its parts.

    A query part that matches nothing stored, or whose carried-over grasps all came out invalid, gets
    grasps planned directly on it (not counted in attempted / valid).
    """
    from gtp.grasps import Grasps, assign_grasps, plan_grasps  # noqa: F811 (the runtime class)
    from gtp.rays import RayCaster
    from gtp.segmentation import segment_mesh
    from gtp.similarity import SHORTLIST_FACTOR, occupancy_bits, rank_parts
    from gtp.transfer import METHODS, transfer_grasps

    if method not in METHODS:
        raise InvalidInput(f"method {method!r} is not known; use one of {', '.join(METHODS)}")
    seed = service.settings.seed if seed is None else seed
    start = time.perf_counter()
    segmentation = segment_mesh(mesh, seed=seed)
    segmented = time.perf_counter()

    excluded = np.array(sorted({int(i) for i in exclude_object_ids}), dtype=np.int64)
    matches: list[list[Match]] = []
    with service.db.read() as session:
        table = service.index.table(session)
        candidates = np.flatnonzero(~np.isin(table.object_ids, excluded))  # (c,) rows of the table
        ranked: list[list[tuple[int, float]]] = []
        # gtp's ranking re-orders a longer shortlist of the study's by size and surface shape.
        shortlist = top_k * SHORTLIST_FACTOR if method == "gtp" else top_k
        for part in segmentation.parts:
            if len(candidates) == 0:
                ranked.append([])
                continue
            order, distances = rank_parts(
                occupancy_bits(part.superquadric), table.bits[candidates], shortlist
            )
            ids = table.part_ids[candidates[order]]
            ranked.append([(int(i), float(d)) for i, d in zip(ids, distances, strict=True)])
        rows = repositories.get_parts_with_grasps(session, sorted({i for r in ranked for i, _ in r}))
        stored: dict[int, _StoredPart] = {}
        for part_id, row in rows.items():
            grasps, grasp_ids = repositories.grasps_of(row)
            stored[part_id] = _StoredPart(
                repositories.superquadric_of(row),
                grasps,
                grasp_ids,
                row.object_id,
                row.object.name,
                repositories.points_of(row),
            )
    alignments: dict[tuple[int, int], PartAlignment] = {}
    if method == "gtp":
        reranked = [
            _rerank(part, r, stored, top_k) for part, r in zip(segmentation.parts, ranked, strict=True)
        ]
        for part, r in zip(segmentation.parts, reranked, strict=True):
            alignments.update({(part.index, i): alignment for i, _, alignment in r})
        ranked = [[(i, d) for i, d, _ in r] for r in reranked]
    for r in ranked:
        # A part deleted between ranking and loading is skipped.
        matches.append([Match(i, stored[i].object_id, stored[i].object_name, d) for i, d in r if i in stored])
    matched = time.perf_counter()

    caster = RayCaster(mesh)  # one BVH of the query, shared by every transfer and plan below
    found: list[Grasps] = []
    query_part: list[np.ndarray] = []
    source_part: list[np.ndarray] = []
    source_grasp: list[np.ndarray] = []
    attempted = valid = 0
    for part, part_matches in zip(segmentation.parts, matches, strict=True):
        if part.n_faces == 0:
            continue
        for match in part_matches:
            source = stored[match.part_id]
            if len(source.grasps) == 0:
                continue
            carried = transfer_grasps(
                source.superquadric,
                source.grasps,
                part.superquadric,
                mesh,
                part.face_indices,
                gripper_width=gripper_width,
                mu=mu,
                method=method,
                caster=caster,
                source_points=source.points,
                target_points=part.points,
                alignment=alignments.get((part.index, match.part_id)),
            )
            attempted += int(carried.attempted)
            valid += int(carried.valid)
            if len(carried.grasps):
                k = len(carried.grasps)
                found.append(carried.grasps)
                query_part.append(np.full(k, part.index, dtype=np.int64))
                source_part.append(np.full(k, match.part_id, dtype=np.int64))
                source_grasp.append(source.grasp_ids[np.asarray(carried.source_index, dtype=np.int64)])
    transferred_parts = {int(q[0]) for q in query_part}
    n_transferred = sum(len(g) for g in found)
    transfered_at = time.perf_counter()

    needy = [p for p in segmentation.parts if p.n_faces > 0 and p.index not in transferred_parts]
    if needy:
        rng = np.random.default_rng(seed)
        for part in needy:
            n = min(max_grasps, PLANNED_PER_PART)
            planned = plan_grasps(
                mesh, n, gripper_width=gripper_width, mu=mu, rng=rng, caster=caster, faces=part.face_indices
            )
            mine = planned.grasps.take(assign_grasps(planned.grasps, segmentation.face_labels) == part.index)
            if len(mine):
                found.append(mine)
                query_part.append(np.full(len(mine), part.index, dtype=np.int64))
                source_part.append(np.full(len(mine), -1, dtype=np.int64))
                source_grasp.append(np.full(len(mine), -1, dtype=np.int64))
    planned_at = time.perf_counter()

    grasps = Grasps.concatenate(found)
    k = len(grasps)
    flags = np.zeros(k, dtype=bool)
    flags[:n_transferred] = True
    q = np.concatenate(query_part) if query_part else np.zeros(0, dtype=np.int64)
    sp = np.concatenate(source_part) if source_part else np.zeros(0, dtype=np.int64)
    sg = np.concatenate(source_grasp) if source_grasp else np.zeros(0, dtype=np.int64)
    order = np.argsort(-grasps.quality, kind="stable")[:max_grasps]
    done = time.perf_counter()
    timing = {
        "segment": (segmented - start) * 1e3,
        "match": (matched - segmented) * 1e3,
        "transfer": (transfered_at - matched) * 1e3,
        "plan": (planned_at - transfered_at) * 1e3,
        "total": (done - start) * 1e3,
    }
    return TransferOutcome(
        segmentation=segmentation,
        matches=matches,
        grasps=grasps.take(order),
        query_part=q[order],
        transferred=flags[order],
        source_part_id=sp[order],
        source_grasp_id=sg[order],
        attempted=attempted,
        valid=valid,
        timing_ms=timing,
    )


# ---- bulk loading -------------------------------------------------------------------------------
def load_demo(service: Service) -> list[StoredObject]:
    """Store the demo catalog through the same path as POST /parts; nothing new on a re-run."""
    from gtp.catalog import demo_catalog

    stored = []
    for item in demo_catalog():
        data = export_ply(item.mesh)
        loaded = read_mesh(service, data, "ply")
        stored.append(
            store_object(
                service,
                data,
                loaded,
                name=item.name,
                category=item.category,
                grasps_per_part=service.settings.grasps_per_part,
                gripper_width=0.085,
                mu=0.5,
            )
        )
    return stored


def export_ply(mesh: trimesh.Trimesh) -> bytes:
    """The mesh as binary PLY bytes: what `gtp demo` and `gtp eval` upload for a generated mesh."""
    data = mesh.export(file_type="ply", encoding="binary")
    if not isinstance(data, bytes):
        raise TypeError(f"PLY export gave {type(data).__name__}, expected bytes")
    return data


def sha256_of(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def stored_sha256s(service: Service, candidates: Sequence[str]) -> set[str]:
    """The candidates already stored."""
    with service.db.read() as session:
        return {s for s in candidates if repositories.find_object_by_sha256(session, s) is not None}


# ---- viewer
def parts_for_view(service: Service, part_ids: Sequence[int]) -> dict[int, PartRow]:
    """Stored parts by id with their grasps and sample points loaded (what the viewer draws)."""
    with service.db.read() as session:
        return repositories.get_parts_with_grasps(session, part_ids)


def object_for_view(service: Service, object_id: int) -> tuple[ObjectRow, dict[int, PartRow]]:
    """The object (404 when unknown) and its parts by id with grasps and sample points loaded."""
    row = get_object(service, object_id)
    return row, parts_for_view(service, [p.id for p in row.parts])


def page_objects(
    service: Service, *, limit: int, after_id: int | None, offset: int
) -> tuple[list[ObjectRow], int]:
    """Stored objects by id after `after_id` (keyset; else `offset`), and how many are stored in all."""
    import sqlalchemy as sa

    with service.db.read() as session:
        total, _ = repositories.count_rows(session)
        if after_id is None:
            return repositories.list_objects(session, limit=limit, offset=offset), total
        # A keyset form of repositories.list_objects; it belongs there once store/ is free to change.
        query = sa.select(ObjectRow).where(ObjectRow.id > after_id).order_by(ObjectRow.id).limit(limit)
        return list(session.scalars(query)), total
