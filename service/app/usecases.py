"""What the service does, independent of HTTP: read meshes, store, look up, segment and plan.

Routes and the CLI call these; the transfer use-case is service.app.transfers.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import PurePath
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from sqlalchemy.exc import IntegrityError

from gtp.budget import BudgetExceeded
from gtp.catalog import CatalogObject, demo_catalog
from gtp.grasps import DEFAULT_MU
from gtp.knowledge import prior_mean
from gtp.meshfile import (
    LoadedMesh,
    MeshError,
    MeshLimits,
    UnsupportedFormat,
    check_declared,
    for_storage,
    load_mesh,
    normalise_format,
)
from gtp.poses import CollisionChecker
from gtp.robot_grasps import plan_part_robot_grasps, plan_robot_grasps
from gtp.segmentation import SegmentParams
from gtp.similarity import N_BYTES, occupancy_bits
from gtp.simulation import ShakeTest, SimulationUnavailable, mass_properties
from service.api.problems import as_service_error
from service.app.grippers import StoredHands, gripper_label, resolve_gripper
from service.app.grippers import install as install_hands
from service.app.grippers import uninstall as uninstall_hands
from service.app.success_model import ModelCache, query_prior
from service.errors import InvalidMesh, NotFound, PayloadTooLarge, UnsupportedMediaType
from service.infra.admission import SingleFlight
from service.infra.helper import MeshReaders, ReadRefused, mesh_readers
from service.infra.mesh_cache import MeshCache
from service.infra.part_index import PartIndex
from service.settings import Settings
from service.store import Database, packing, repositories
from service.store.models import ObjectRow, PartRow

if TYPE_CHECKING:
    from gtp.gripper import Gripper
    from gtp.robot_grasps import RobotPlanResult
    from gtp.segmentation import Segmentation

log = logging.getLogger("gtp.service")

# Told the fraction done (0..1) and the stage's name as a long store goes on (the job queue's progress).
Progress = Callable[[float, str], None]


def _no_progress(_fraction: float, _message: str) -> None:
    return None


@dataclass
class Service:
    """The settings, the database and the in-memory ranking keys: what every use-case needs."""

    settings: Settings
    db: Database
    index: PartIndex
    in_flight: SingleFlight = field(default_factory=SingleFlight)  # sha256s being stored right now
    meshes: MeshCache = field(default_factory=lambda: MeshCache(0))  # prepared query meshes
    models: ModelCache = field(default_factory=ModelCache)  # success models of the stored trials
    readers: MeshReaders | None = None  # processes uploads are parsed in (None: parsed here)
    hands: StoredHands = field(init=False)  # users' hands (POST /grippers)

    def __post_init__(self) -> None:
        self.hands = StoredHands(self.db)
        install_hands(self.hands)

    @classmethod
    def from_settings(cls, settings: Settings | None = None) -> Service:

        settings = settings or Settings()
        db = Database(
            settings.database_url,
            busy_timeout_ms=settings.sqlite_busy_timeout_ms,
            lock_timeout_ms=settings.postgres_lock_timeout_ms,
            workers=settings.workers,
            pool_timeout_s=settings.db_pool_timeout_s,
            probe_timeout_s=settings.health_timeout_s,
        )
        meshes = MeshCache(settings.mesh_cache_faces, settings.helper_faces)
        readers = None
        if settings.parse_in_helper:
            readers = mesh_readers(settings.workers, settings.parse_memory_bytes)
        return cls(settings=settings, db=db, index=PartIndex(N_BYTES), meshes=meshes, readers=readers)

    def close(self) -> None:
        uninstall_hands(self.hands)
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
    s = service.settings
    limits = mesh_limits(s)
    try:
        # Counts and headers here, at once; the elements themselves in a mesh reader.
        check_declared(data, file_format, max_faces=s.max_faces, limits=limits)
        if service.readers is not None:
            read = service.readers.read(data, file_format, s.max_faces, limits, s.request_timeout_s)
            if read is not None:
                return _loaded(*read)
        return load_mesh(data, file_format, max_faces=s.max_faces, limits=limits)
    except UnsupportedFormat as error:
        raise UnsupportedMediaType(str(error)) from error
    except MeshError as error:
        raise InvalidMesh(str(error)) from error
    except ReadRefused as error:
        raise _refusal(error, s.parse_memory_bytes) from error


def mesh_limits(settings: Settings) -> MeshLimits:
    """What an uploaded file may declare, from the settings."""
    return MeshLimits(
        max_vertices=settings.max_vertices,
        max_glb_nodes=settings.max_glb_nodes,
        max_glb_accessors=settings.max_glb_accessors,
        max_glb_buffers=settings.max_glb_buffers,
        max_obj_groups=settings.max_obj_groups,
        max_glb_json_bytes=settings.max_glb_json_bytes,
    )


def _loaded(
    vertices: np.ndarray,
    faces: np.ndarray,
    input_faces: np.ndarray,
    watertight: bool,
    fmt: str,
    n_input_faces: int,
    warnings: tuple[str, ...],
) -> LoadedMesh:
    """The LoadedMesh of a mesh reader's answer (service.infra.helper)."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    return LoadedMesh(mesh, watertight, fmt, input_faces, n_input_faces, warnings)


def _refusal(error: ReadRefused, memory_bytes: int) -> Exception:
    if error.kind == "unsupported":
        return UnsupportedMediaType(error.message)
    if error.kind == "mesh":
        return InvalidMesh(error.message)
    if error.kind == "memory":
        return PayloadTooLarge(
            f"reading the file needs more memory than the limit of {memory_bytes} bytes "
            "(GTP_PARSE_MEMORY_BYTES); send a smaller or simplified mesh"
        )
    log.warning("mesh reader failed: %s", error.message)
    return InvalidMesh(
        "the file could not be read (the reader stopped on it); check that it is a complete, valid "
        "mesh file, or send a smaller one"
    )


# ---- segmentation and direct planning -----------------------------------------------------------
def segment(service: Service, mesh: trimesh.Trimesh) -> Segmentation:
    """The mesh's parts, seeded by the service's seed (kept in the service's MeshCache)."""
    return service.meshes.prepare(mesh, service.settings.seed).segmentation


def plan(
    service: Service,
    mesh: trimesh.Trimesh,
    n: int,
    *,
    gripper: Gripper,
    mu: float,
    plane: np.ndarray | None = None,
) -> RobotPlanResult:
    """RobotPlanResult of direct planning of n robust, collision-free grasps on the whole mesh (the hand
    kept above the support plane, when given)."""
    rng = np.random.default_rng(service.settings.seed)
    checker = None if plane is None else CollisionChecker(mesh, plane)
    return plan_robot_grasps(mesh, n, gripper, mu, rng=rng, checker=checker)


@dataclass(frozen=True)
class RatedPlan:
    """Planned grasps rated by their predicted success, best first, and what rated them ('learned' or
    'robust_quality'); (k,) predicted."""

    result: RobotPlanResult
    predicted: np.ndarray
    prior: str


def plan_rated(
    service: Service,
    mesh: trimesh.Trimesh,
    n: int,
    *,
    gripper: Gripper,
    mu: float,
    plane: np.ndarray | None = None,
) -> RatedPlan:
    """The n of 2n planned grasps the stored trials' success model rates best (GTP_PRIOR=learned, once it
    exists), else n planned grasps by robust quality; either way with each one's predicted success."""
    model = None
    if service.settings.prior == "learned":
        with service.db.read() as session:
            model = service.models.model(session)
    if model is None:
        result = plan(service, mesh, n, gripper=gripper, mu=mu, plane=plane)
        rq = result.grasps.robust_quality
        return _rated(result, prior_mean(rq), "robust_quality")
    result = plan(service, mesh, 2 * n, gripper=gripper, mu=mu, plane=plane)
    score = query_prior(model, mass_properties(mesh), gripper)
    return _rated(result, prior_mean(score(result.grasps)), "learned", n)


def _rated(result: RobotPlanResult, predicted: np.ndarray, prior: str, keep: int | None = None) -> RatedPlan:
    """The result's grasps best predicted first (quality breaks ties), the first `keep` of them."""
    order = np.lexsort((-result.grasps.grasps.quality, -predicted))[:keep]
    kept = replace(result, grasps=result.grasps.take(order))
    return RatedPlan(kept, predicted[order], prior)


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
    gripper_width: float | None = None,
    mu: float,
    gripper: Gripper | str | None = None,
    progress: Progress | None = None,
) -> StoredObject:
    """Segment the mesh, plan robot grasps per part for the gripper and store it all in one transaction.

    gripper: a Gripper, preset name or JSON text (default robotiq-2f85); gripper_width overrides its opening.

    The same bytes again give the stored object back. Identical uploads in flight at once are computed
    once: the others wait for the first and return what it stored. The expensive work runs outside the
    write lock; the write re-checks the sha256 under the lock (SQLite) or relies on the unique index
    (Postgres).
    """
    sha256 = hashlib.sha256(data).hexdigest()
    while True:
        with service.db.read() as session:
            existing = repositories.find_object_by_sha256(session, sha256)
        if existing is not None:
            return StoredObject(existing, created=False)
        with service.in_flight.lead(sha256) as leader:
            if leader:
                return _compute_and_store(
                    service,
                    sha256,
                    loaded,
                    name=name,
                    category=category,
                    grasps_per_part=grasps_per_part,
                    gripper_width=gripper_width,
                    mu=mu,
                    gripper=gripper,
                    progress=progress or _no_progress,
                )
        # Another request was storing the same bytes: look again for its object (or take over).


def _compute_and_store(
    service: Service,
    sha256: str,
    loaded: LoadedMesh,
    *,
    name: str,
    category: str | None,
    grasps_per_part: int,
    gripper_width: float | None,
    mu: float,
    gripper: Gripper | str | None,
    progress: Progress,
) -> StoredObject:

    gripper = resolve_gripper(gripper, gripper_width)

    # Segmented, planned and kept in storage form: the stored mesh is the one the parts were cut from.
    loaded = for_storage(loaded)
    mesh = loaded.mesh
    progress(0.1, "segmenting")
    segmentation = segment(service, mesh)
    progress(0.4, "planning")
    new_parts = _planned_parts(service, mesh, segmentation, grasps_per_part, gripper, mu)
    progress(0.9, "storing")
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
                vertices=mesh.vertices,
                faces=mesh.faces,
                # The parts' points are segmentation's surface sample: the mesh's grid sample.
                sampled_with=(packing.SURFACE_SAMPLE_SEED, SegmentParams().n_samples),
            )
    except IntegrityError:
        # Postgres: a concurrent request stored the same bytes first; its object is the answer.
        with service.db.read() as session:
            existing = repositories.find_object_by_sha256(session, sha256)
        if existing is None:
            raise
        return StoredObject(existing, created=False)
    log.debug("stored object %d %r: %d parts", row.id, name, len(new_parts))
    if service.settings.simulate:
        _simulate_stored(service, row.id, mu)
    return StoredObject(row, created=True)


def _planned_parts(
    service: Service,
    mesh: trimesh.Trimesh,
    segmentation: Segmentation,
    grasps_per_part: int,
    gripper: Gripper,
    mu: float,
) -> list[repositories.NewPart]:
    """The parts of the segmentation of the mesh, each with robot grasps planned for the gripper."""
    rng = np.random.default_rng(service.settings.seed)
    per_part = plan_part_robot_grasps(mesh, segmentation.face_labels, grasps_per_part, gripper, mu, rng=rng)
    return [
        repositories.NewPart(
            index=part.index,
            superquadric=part.superquadric,
            face_indices=part.face_indices,
            points=part.points,
            occupancy=occupancy_bits(part.superquadric),
            grasps=per_part[part.index].grasps,
            pose=per_part[part.index].pose,
            robust_quality=per_part[part.index].robust_quality,
            clearance=per_part[part.index].clearance,
            gripper=gripper_label(gripper),
        )
        for part in segmentation.parts
    ]


def _simulate_stored(service: Service, object_id: int, mu: float) -> None:
    """GTP_SIMULATE: shake-test the new object's grasps, after the write. The object stays stored when
    the simulation cannot run or runs out of time; the log says so and `gtp simulate` catches up."""
    # Imported here: service.app.simulate builds on this module's Service (a top-level import is circular).
    from service.app.simulate import simulate_object

    settings = service.settings
    test = ShakeTest(
        pose_noise_m=settings.simulate_pose_noise_mm / 1000, pose_noise_deg=settings.simulate_pose_noise_deg
    )
    try:
        summary = simulate_object(
            service, object_id, mu=mu, test=test, trials=settings.simulate_trials,
            engine=settings.simulate_engine,
        )  # fmt: skip
    except (SimulationUnavailable, BudgetExceeded) as error:
        log.warning("object %d stored without simulated outcomes: %s", object_id, error)
        return
    log.info("object %d: %d of %d physics trials held", object_id, summary.passed, summary.trials)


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
    service.index.forget_object(object_id)


def list_parts(
    service: Service, *, limit: int, offset: int, category: str | None, after_id: int = 0
) -> list[PartRow]:
    with service.db.read() as session:
        return repositories.list_parts(
            session, limit=limit, offset=offset, category=category, after_id=after_id
        )


def get_part(service: Service, part_id: int) -> PartRow:
    with service.db.read() as session:
        row = repositories.get_part(session, part_id)
    if row is None:
        raise NotFound(f"there is no part {part_id}; GET /parts lists the stored ones")
    return row


def health(service: Service) -> dict[str, object]:
    """What is stored, read with short timeouts; status 'degraded' (and no counts) when the database
    does not answer in time."""
    try:
        with service.db.quick_read() as session:
            n_objects, n_parts = repositories.count_rows(session)
    except Exception as error:
        if as_service_error(error) is None:
            raise
        log.warning("health: database unavailable: %s", str(error).splitlines()[0] if str(error) else error)
        return {
            "status": "degraded",
            "database": service.db.kind,
            "objects": None,
            "parts": None,
            "detail": "the database does not answer; requests that read or write will get 503 until it does",
        }
    return {"status": "ok", "database": service.db.kind, "objects": n_objects, "parts": n_parts}


def store_upload(
    service: Service,
    data: bytes,
    file_format: str,
    *,
    name: str,
    category: str | None,
    grasps_per_part: int,
    mu: float,
    gripper: Gripper | str | None = None,
    gripper_width: float | None = None,
    progress: Progress | None = None,
) -> tuple[StoredObject, LoadedMesh]:
    """Read uploaded mesh bytes and store the object: the one sequence behind POST /parts, the job
    queue, `gtp demo`, `gtp ingest` and `gtp eval`. Returns the stored object and the cleaned mesh."""
    loaded = read_mesh(service, data, file_format)
    stored = store_object(
        service, data, loaded, name=name, category=category, grasps_per_part=grasps_per_part,
        gripper_width=gripper_width, mu=mu, gripper=gripper, progress=progress,
    )  # fmt: skip
    return stored, loaded


def store_warnings(stored: StoredObject, loaded: LoadedMesh, grasps_per_part: int) -> list[str]:
    """What POST /parts warns of: the mesh's warnings, and a new object stored without grasps."""
    said = list(loaded.warnings)
    if stored.created and grasps_per_part == 0:
        said.append(
            f"grasps_per_part=0: object {stored.row.id} and its {len(stored.row.parts)} parts are stored "
            "without grasps, so /transfer carries nothing from them until grasps are added with "
            f"POST /objects/{stored.row.id}/grasps; send grasps_per_part > 0 to plan them on upload"
        )
    return said


# ---- bulk loading -------------------------------------------------------------------------------
def load_demo(service: Service, gripper: Gripper | str | None = None) -> list[StoredObject]:
    """Store the demo catalog through the same path as POST /parts; nothing new on a re-run.

    gripper: the one its grasps are planned for (default robotiq-2f85, 0.085 opening).
    """

    stored = []
    for item in demo_catalog():
        done, loaded = store_upload(
            service,
            export_ply(item.mesh),
            "ply",
            name=item.name,
            category=item.category,
            grasps_per_part=service.settings.grasps_per_part,
            mu=DEFAULT_MU,
            gripper=gripper,
        )
        _tag_demo_parts(service, done.row.id, item, loaded)
        stored.append(done)
    return stored


def _tag_demo_parts(service: Service, object_id: int, item: CatalogObject, loaded: LoadedMesh) -> None:
    """Tag each stored part of a catalog object with the name of the generated part ('handle', 'neck',
    'bulb' ...) that holds at least half of its faces, so that `task=handle` works on the demo catalog.

    Also for a demo object stored before the demo was tagged (or by a run stopped before this step), but
    never over tags a user set: an object with any tagged part is left as it is.

    loaded: the generated mesh as uploaded and cleaned (store_upload); the stored faces are its storage
    form's, each naming the generated face it came from, which is put together only when there is
    something to tag."""
    names: dict[int, str] = {}
    with service.db.read() as session:  # a write lock only when there is something to tag
        parts = repositories.get_parts_of_object(session, object_id)
        if any(repositories.tags_of(part) for part in parts):
            return
        labels = repositories.object_face_labels(session, object_id)
        input_faces = for_storage(loaded).input_faces
        if labels is None or len(labels) != len(input_faces) or input_faces.max() >= len(item.face_labels):
            return  # the stored mesh is not made of the generated one's faces: no truth to read
        stored_truth = item.face_labels[input_faces]  # (f,) the generated part of each stored face
        for part in parts:
            truth = stored_truth[labels == part.index]
            if len(truth) == 0:
                continue
            counts = np.bincount(truth, minlength=len(item.part_names))
            if 2 * counts.max() >= len(truth):
                names[part.id] = item.part_names[int(counts.argmax())]
    if names:
        with service.db.write() as session:
            for part_id, name in names.items():
                repositories.tag_part(session, part_id, [name], replace=False)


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
