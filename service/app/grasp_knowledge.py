"""What is known of stored grasps: outcomes of trials, tags, and labelled grasps imported onto an object.

The success estimate and the prediction carried by transfer are gtp.knowledge; this module reads and
writes what they are computed from.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np
import trimesh
from sqlalchemy.exc import IntegrityError
from trimesh.collision import CollisionManager

from gtp.grasps import DEFAULT_MU, Grasps
from gtp.hand import approach_q, hand_of
from gtp.jsonlimits import JsonLimits, JsonRefused, loads_bounded
from gtp.knowledge import success_estimate
from gtp.rays import RayCaster
from gtp.robot_grasps import evaluate_poses, rigid_poses
from gtp.sweep import close_pads
from service.api.jsonin import limits_of, parse_json
from service.app.grippers import MAX_GRIPPER_JSON_BYTES, gripper_label, resolve_gripper
from service.app.pose_evaluation import MAX_POSES
from service.app.usecases import Service
from service.errors import Conflict, InvalidInput, NotFound
from service.store import repositories
from service.store.models import StoredGrasp

# Tags are stored lower-case and stripped: 'Handle ' and 'handle' are one tag.
MAX_TAGS = 32
MAX_TAG_LENGTH = 50
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
FLEX_LABEL = "grasps/qualities/flex/object_in_gripper"
# A given pose equal to a stored grasp's pose of the same object and gripper (to this many decimals, in
# metres) is that grasp: its label becomes an outcome of it and nothing new is stored.
SAME_POSE_DECIMALS = 9


def _missing_grasp(grasp_id: int) -> NotFound:
    return NotFound(f"there is no grasp {grasp_id}; GET /parts/{{id}} lists a part's grasps with their ids")


def normalise_tags(tags: list[Any]) -> list[str]:
    """The tags stripped, lower-cased, sorted and unique; InvalidInput says which one is wrong."""
    if len(tags) > MAX_TAGS:
        raise InvalidInput(f"{len(tags)} tags is over the limit of {MAX_TAGS}; send fewer")
    clean = set()
    for tag in tags:
        if not isinstance(tag, str):
            raise InvalidInput(f"tag {tag!r} is not a string; tags are words such as 'handle' or 'avoid'")
        text = tag.strip().lower()
        if not 1 <= len(text) <= MAX_TAG_LENGTH or "\x00" in text:
            raise InvalidInput(
                f"tag {tag!r} must be 1 to {MAX_TAG_LENGTH} characters (no NUL) once stripped of spaces"
            )
        clean.add(text)
    return sorted(clean)


@dataclass(frozen=True)
class GraspKnowledge:
    """A stored grasp with its outcomes, success estimate (gtp.knowledge) and tags."""

    row: StoredGrasp
    object_id: int
    trials: int
    successes: int
    estimate: float
    tags: list[str]


def grasp_knowledge(service: Service, grasp_id: int) -> GraspKnowledge:
    """The stored grasp and what is known of it; NotFound when there is none."""
    with service.db.read() as session:
        row = repositories.get_grasp(session, grasp_id)
        if row is None:
            raise _missing_grasp(grasp_id)
        trials, successes = repositories.outcome_counts(session, [grasp_id]).get(grasp_id, (0, 0))
        object_id = row.object_id
        tags = repositories.tags_of(row)
    rq = np.nan if row.robust_quality is None else row.robust_quality
    estimate = float(success_estimate(trials, successes, rq))
    return GraspKnowledge(row, object_id, trials, successes, estimate, tags)


def record_outcome(
    service: Service, grasp_id: int, *, success: bool, source: str, note: str | None
) -> GraspKnowledge:
    """The grasp's knowledge after one more trial; NotFound when there is no such grasp."""
    with service.db.write() as session:
        if not repositories.grasp_exists(session, grasp_id):
            raise _missing_grasp(grasp_id)
        repositories.add_outcomes(session, [grasp_id], [success], source, note)
    return grasp_knowledge(service, grasp_id)


def tag(service: Service, kind: str, row_id: int, tags: list[Any], *, replace: bool) -> list[str]:
    """The part's or grasp's tags after adding these (replace: setting them); NotFound when it is absent."""
    clean = normalise_tags(tags)
    write = repositories.tag_part if kind == "part" else repositories.tag_grasp
    with service.db.write() as session:
        result = write(session, row_id, clean, replace=replace)
    if result is None:
        if kind == "part":
            raise NotFound(f"there is no part {row_id}; GET /parts lists the stored ones")
        raise _missing_grasp(row_id)
    return result


# ---- import of labelled grasps --------------------------------------------------------------------
@dataclass(frozen=True)
class LabelledPoses:
    """k given gripper poses: (k, 4, 4) float, (k,) float success 1/0 (NaN: no label), the file's gripper."""

    pose: np.ndarray
    success: np.ndarray
    gripper: str | None = None


def parse_grasps_file(data: bytes, limits: JsonLimits | None = None) -> LabelledPoses:
    """The poses and labels of an ACRONYM-style HDF5 file or a JSON array [{"pose", "success"?}].

    JSON is read within `limits` (service.api.jsonin); an HDF5 file's datasets are checked (links, shape,
    type) before any of their data is read."""
    if data.startswith(HDF5_MAGIC):
        return _parse_hdf5(data)
    hint = (
        "the grasps file is neither an HDF5 file nor valid JSON; send an ACRONYM-style .h5 file or a "
        'JSON array [{"pose": 4x4 rows, "success": true|false}]'
    )
    items: Any = parse_json(data, "grasps", limits, hint)
    if isinstance(items, dict) and isinstance(items.get("grasps"), list):
        items = items["grasps"]  # the JSON export of GET /objects/{id}/grasps
    if not isinstance(items, list) or not items:
        raise InvalidInput('grasps must be a non-empty JSON array [{"pose": 4x4 rows, "success"?: bool}]')
    _check_count(len(items))
    poses, labels = [], []
    for i, item in enumerate(items):
        pose = item.get("pose") if isinstance(item, dict) else None
        if not _is_matrix(pose):
            raise InvalidInput(f'grasp {i} has no "pose" of 4 rows of 4 numbers')
        success = item.get("success")
        if success is not None and not isinstance(success, bool):
            raise InvalidInput(f'grasp {i}: "success" must be true, false or absent')
        poses.append(pose)
        labels.append(np.nan if success is None else float(success))
    return LabelledPoses(np.asarray(poses, dtype=np.float64), np.asarray(labels, dtype=np.float64))


def _check_count(k: int) -> None:
    if k > MAX_POSES:
        raise InvalidInput(f"{k} grasps is over the limit of {MAX_POSES}; send them in batches")


def _is_matrix(pose: Any) -> bool:
    return (
        isinstance(pose, list)
        and len(pose) == 4
        and all(isinstance(r, list) and len(r) == 4 for r in pose)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for r in pose for v in r)
    )


def _parse_hdf5(data: bytes) -> LabelledPoses:
    try:
        with h5py.File(io.BytesIO(data), "r") as f:
            transforms = _dataset(f, "grasps/transforms")
            if transforms is None or transforms.ndim != 3 or transforms.shape[1:] != (4, 4):
                raise InvalidInput("the HDF5 file has no grasps/transforms dataset of shape (N, 4, 4)")
            _check_count(transforms.shape[0])
            _check_numbers(transforms, "grasps/transforms")
            pose = np.asarray(transforms[()], dtype=np.float64)
            labels = _dataset(f, FLEX_LABEL)
            success = np.full(len(pose), np.nan)
            if labels is not None:
                success = _flex_labels(labels, len(pose))
            gripper = _file_gripper(_small_attribute(f["grasps"], "gripper"))
    except InvalidInput:
        raise
    except (OSError, ValueError, TypeError, KeyError, RuntimeError) as error:
        raise InvalidInput(
            f"the HDF5 file cannot be read ({error}); send an ACRONYM-style .h5 file"
        ) from error
    if len(pose) == 0:
        raise InvalidInput("grasps/transforms holds no grasps")
    return LabelledPoses(pose, success, gripper)


def _dataset(f: h5py.File, path: str) -> h5py.Dataset | None:
    """The dataset at path, None when there is none; InvalidInput when it or a group on the way is not
    stored in this file (a link, or a virtual or external dataset, would read other files of the server)."""
    node: Any = f
    for name in path.split("/"):
        if not isinstance(node, h5py.Group) or name not in node:
            return None
        if not isinstance(node.get(name, getlink=True), h5py.HardLink):
            raise InvalidInput(f"{path} goes through a link in the HDF5 file; store the data itself")
        node = node[name]
    if not isinstance(node, h5py.Dataset):
        return None
    if node.is_virtual or node.external:
        raise InvalidInput(f"{path} is stored outside the HDF5 file; store the data in the file itself")
    return node


def _check_numbers(dataset: h5py.Dataset, path: str) -> None:
    if dataset.dtype.kind not in "biuf":
        raise InvalidInput(f"{path} holds {dataset.dtype} values; it must hold numbers")


def _flex_labels(dataset: h5py.Dataset, k: int) -> np.ndarray:
    """(k,) float 0/1 of ACRONYM's object_in_gripper, checked (its shape and type before its data)."""
    _check_numbers(dataset, FLEX_LABEL)
    if dataset.size != k or dataset.ndim > 2:
        raise InvalidInput(
            f"{FLEX_LABEL} declares shape {dataset.shape}; it must hold one 0 or 1 per transform ({k})"
        )
    values = np.asarray(dataset[()], dtype=np.float64).reshape(-1)
    if not np.isin(values, (0.0, 1.0)).all():
        raise InvalidInput(f"{FLEX_LABEL} must hold one 0 or 1 per transform ({k})")
    return values


def _small_attribute(group: h5py.Group, name: str) -> Any:
    """The attribute's value when it is one short string or number (its shape and size are read
    first), else None."""
    if name not in group.attrs:
        return None
    attribute = group.attrs.get_id(name)
    if attribute.shape not in ((), (1,)) or attribute.get_storage_size() > MAX_GRIPPER_JSON_BYTES:
        return None
    return group.attrs[name]


def _file_gripper(attribute: Any) -> str | None:
    """The gripper named in a gtp export's grasps attribute, when it names exactly one."""
    if isinstance(attribute, np.ndarray) and attribute.shape == (1,):
        attribute = attribute[0]
    if isinstance(attribute, bytes):
        attribute = attribute.decode("utf-8", errors="replace")
    if not isinstance(attribute, str) or len(attribute) > MAX_GRIPPER_JSON_BYTES:
        return None
    try:
        grippers = loads_bounded(attribute, JsonLimits(max_bytes=MAX_GRIPPER_JSON_BYTES), "gripper")
    except JsonRefused:
        return None
    if not isinstance(grippers, list) or len(grippers) != 1:
        return None
    only = grippers[0]
    return only if isinstance(only, str) else json.dumps(only)


@dataclass(frozen=True)
class ImportResult:
    """Per given pose its grasp id (None where refused); counts; (index, reason) of each refusal."""

    grasp_ids: list[int | None]
    stored: int
    existing: int
    outcomes: int
    refused: list[tuple[int, str]]


@dataclass(frozen=True)
class _Target:
    mesh: trimesh.Trimesh
    face_labels: np.ndarray  # (f,) int part index of each face, -1 for none
    part_ids: np.ndarray  # (p,) int stored part id by part index
    known: dict[tuple[bytes, str | None], int]  # (rounded pose, gripper label) -> stored grasp id


def import_grasps(
    service: Service,
    object_id: int,
    data: bytes,
    *,
    gripper: str | None = None,
    gripper_width: float | None = None,
    source: str = "import",
    mu: float = DEFAULT_MU,
) -> ImportResult:
    """Check each given pose on the stored object's mesh, store those that hold on one part, and record
    their labels as outcomes (docs/api.md, POST /objects/{id}/grasps)."""
    given = parse_grasps_file(data, limits_of(service.settings))
    hand = resolve_gripper(gripper or given.gripper, gripper_width)
    label = gripper_label(hand)
    target = _load_target(service, object_id)
    k = len(given.pose)
    ids: list[int | None] = [None] * k
    for i, pose in enumerate(given.pose):
        ids[i] = target.known.get((_pose_key(pose), label))
    todo = np.array([i for i in range(k) if ids[i] is None], dtype=np.int64)
    reasons, part, evaluation = _check(target, given.pose[todo], hand, mu, service.settings.seed)
    ok = np.array([r is None for r in reasons], dtype=bool)
    refused = [(int(i), r) for i, r in zip(todo, reasons, strict=True) if r is not None]
    new = todo[ok]
    grasps = Grasps(
        evaluation.contacts[ok], evaluation.normals[ok], evaluation.quality[ok], evaluation.faces[ok]
    )
    try:
        with service.db.write() as session:
            if repositories.get_object(session, object_id) is None:
                raise _missing_object(object_id)
            new_ids = repositories.add_grasps(
                session, target.part_ids[part[ok]].tolist(), grasps, given.pose[new],
                evaluation.robust_quality[ok], label,
            )  # fmt: skip
            for i, grasp_id in zip(new.tolist(), new_ids, strict=True):
                ids[i] = grasp_id
            labelled = [i for i in range(k) if ids[i] is not None and not np.isnan(given.success[i])]
            outcomes = repositories.add_outcomes(
                session,
                [grasp_id for grasp_id in (ids[i] for i in labelled) if grasp_id is not None],
                [given.success[i] == 1.0 for i in labelled],
                source,  # type: ignore[misc]
            )
    except IntegrityError as error:  # Postgres: the object went away between the check and the insert
        raise _missing_object(object_id) from error
    return ImportResult(ids, len(new_ids), k - len(todo), outcomes, refused)


def _missing_object(object_id: int) -> NotFound:
    return NotFound(f"there is no object {object_id}; GET /objects lists the stored ones")


def _pose_key(pose: np.ndarray) -> bytes:
    return (np.round(np.asarray(pose, dtype=np.float64), SAME_POSE_DECIMALS) + 0.0).tobytes()


def _load_target(service: Service, object_id: int) -> _Target:
    """The stored object's mesh, part of every face and its stored grasps' poses; 404 / 409 when missing."""
    with service.db.read() as session:
        if repositories.get_object(session, object_id) is None:
            raise _missing_object(object_id)
        mesh = repositories.stored_mesh(session, object_id)  # one decode for the mesh and its labels
        if mesh is None or mesh.vertices is None or mesh.faces is None:
            raise Conflict(
                f"object {object_id} was stored before gtp kept meshes, so given poses cannot be checked "
                "on it; DELETE it and POST /parts the mesh again"
            )
        parts = repositories.get_parts_of_object(session, object_id)
        stored = repositories.object_grasps(session, object_id)
    vertices, faces = mesh.vertices, mesh.faces
    labels = np.full(len(faces), -1, dtype=np.int64) if mesh.labels is None else mesh.labels
    part_ids = np.zeros(max((p.index for p in parts), default=-1) + 1, dtype=np.int64)
    part_ids[[p.index for p in parts]] = [p.id for p in parts]
    posed = np.isfinite(stored.pose).all(axis=(1, 2))
    known = {
        (_pose_key(stored.pose[i]), stored.grippers[i]): int(stored.ids[i]) for i in np.flatnonzero(posed)
    }
    return _Target(trimesh.Trimesh(vertices, faces, process=False), labels, part_ids, known)


def _check(
    target: _Target, poses: np.ndarray, hand: Any, mu: float, seed: int
) -> tuple[list[str | None], np.ndarray, Any]:
    """Per pose None (the hand can take it) or why it is refused; (k,) int part index; the evaluation.

    A pose is refused only when it is not rigid, when the hand collides with the object along its closing
    sweep (the voxel sweep's verdict confirmed on the exact link meshes: _sweep_collides) or when its pads
    close on nothing; a pose whose pads touch is kept whatever its quality, with its outcome."""
    k = len(poses)
    rigid = rigid_poses(poses)
    # Poses that are not rigid are scored as the identity (and refused); the rest as given.
    safe = np.where(rigid[:, None, None], np.nan_to_num(poses), np.eye(4))
    evaluation = evaluate_poses(target.mesh, safe, hand, mu, rng=np.random.default_rng(seed))
    assert evaluation.faces is not None  # evaluate_poses always reports the faces
    collides = ~evaluation.collision_free
    recheck = np.flatnonzero(collides & evaluation.closed & rigid)
    if len(recheck):
        collides[recheck] = _sweep_collides(target.mesh, hand, safe[recheck])
    faces = np.maximum(evaluation.faces, 0)
    labels = target.face_labels[faces]
    # a grasp whose contacts lie on two parts is stored on the part of the first pad's contact
    part = np.where(labels[:, 0] >= 0, labels[:, 0], labels[:, 1])
    reasons: list[str | None] = []
    for i in range(k):
        if not rigid[i]:
            reasons.append("not a rigid transform: the 3x3 block must be a rotation and the last row 0 0 0 1")
        elif collides[i]:
            reasons.append("the hand at this pose collides with the object (opened or along its sweep)")
        elif not evaluation.closed[i]:
            reasons.append("the pads, closed from the opening at this pose, meet nothing")
        elif part[i] < 0:
            reasons.append("the pads close on faces no part holds")
        else:
            reasons.append(None)
    return reasons, part, evaluation


# The exact check below stops each pad link this far (metres of pad travel) before its stop: at the stop the
# pad touches the object by design.
_PAD_CLEARANCE = 5e-4


def _sweep_collides(mesh: trimesh.Trimesh, gripper: Any, poses: np.ndarray) -> np.ndarray:
    """(m,) bool: some link's exact collision mesh meets the object along the closing sweep of each pose.

    gtp.sweep's voxel check is conservative (its voxels are grown so that nothing is missed): near the pads'
    stops it flags object points within a voxel or two of a pad that never touch it. This re-checks its
    flagged poses on the link meshes themselves (fcl) at the hand's sweep samples: still links at the
    opening, the other moving links up to their side's pad stop, the pad links up to _PAD_CLEARANCE before
    theirs (a pad link that reaches the object before its pad face does collides)."""
    hand = hand_of(gripper)
    q_open = approach_q(gripper, hand)
    stops = close_pads(RayCaster(mesh), hand, poses, q_open)
    world = CollisionManager()
    world.add_object("object", mesh)
    links = CollisionManager()
    for name, link in hand.links.items():
        links.add_object(name, link)
    back = _PAD_CLEARANCE / hand.reach if hand.reach > 0 else 0.0
    toward = 1.0 if hand.q_closed > hand.q_open else -1.0
    out = np.zeros(len(poses), dtype=bool)
    for i, pose in enumerate(poses):
        # each side's last joint value: its pad's stop (or closed when it met nothing), less the clearance
        last = [float(q) - toward * back for q in stops.q[i]]
        far = last[0] if toward * (last[0] - last[1]) > 0 else last[1]
        for q in hand.sweep_samples(q_open, far if toward * (far - q_open) > 0 else q_open):
            placed = hand.link_poses(float(q))
            active = []
            for name in hand.links:
                side = hand.side.get(name, 0)
                limit = last[0] if side < 0 else last[1]
                if (side == 0 and q != q_open) or (side != 0 and toward * (q - limit) > 1e-12):
                    continue
                links.set_transform(name, pose @ placed[name])
                active.append(name)
            if active and _any_hit(links, world, set(active)):
                out[i] = True
                break
    return out


def _any_hit(links: CollisionManager, world: CollisionManager,
             active: set[str]) -> bool:  # fmt: skip
    hit, names = links.in_collision_other(world, return_names=True)
    return bool(hit) and any(a in active or b in active for a, b in names)
