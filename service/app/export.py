"""Export of an object's stored grasps: v2 JSON, ACRONYM HDF5, graspnetAPI arrays or MoveIt Grasp messages.

Every format but JSON holds the posed grasps only: grasps stored before v2 have no pose and are left
out (ACRONYM counts them in the root attribute `skipped_without_pose`, the route in the header
X-Skipped-Without-Pose). `gripper` (a preset name or a gripper's JSON, as the routes take it) keeps the
grasps planned for that hand only.

ACRONYM layout written (the public ACRONYM grasp files, Eppner et al. 2021, read by acronym_tools):
  grasps/transforms                   (N, 4, 4) float64  mesh_from_gripper poses (gripper frame of API.md)
  grasps/qualities/gtp/robust_quality (N,) float64       gtp's robust quality
  grasps/qualities/gtp/quality        (N,) float64       gtp's antipodal quality
  grasps/part_ids, grasps/ids         (N,) int64         the stored part and grasp of each row
  object/file                         the mesh's file name, `<name>.<format>` (load_mesh joins it to a
                                      folder of meshes); object/scale 1.0 (poses are in the mesh's units)
  gripper/type                        ACRONYM's name of the hand ("panda" for the Franka Hand), else gtp's
  gripper/configuration (1,) float64  the opening of one finger at full opening, as ACRONYM writes it
An ACRONYM file describes one hand, so an object whose grasps were planned for several needs `gripper`.
`grasps/qualities/flex/object_in_gripper` is ACRONYM's simulated success label. It is not written: a
thresholded robust quality there would read as a measured outcome (and an importer of ACRONYM files,
gtp's own included, takes it as one). acronym_tools' load_grasps reads it; load_mesh reads object/*.

graspnetAPI layout (GraspGroup's grasp_group_array, float32 (N, 17), one row a grasp):
  [score, width, height, depth, R (9, row-major), t (3), object_id]
graspnetAPI's gripper frame has the approach along x and the jaws closing along y, with t at the grasp
centre: its gripper (plot_gripper_pro_max) has the pads at y = +-width/2 and the finger tips `depth` past
t along x. So R = [approach, closing, approach x closing] = gtp's (z, x, y) columns, t is the grasp
centre of gtp's pose, depth runs from there to gtp's finger tips, height is the finger's size across
both (gtp's finger_width), width the pad separation at the grasp, score the robust quality (the
antipodal quality where none is stored) and object_id the stored object's id. gtp's pose of a row is
[R[:, (1, 2, 0)], t - tcp_depth(width) * R[:, 0]] (the hand's TCP depth at the grasp's width).

MoveIt layout: a JSON list of moveit_msgs/Grasp-shaped objects (API.md v3). grasp_pose is gtp's pose
(the flange, z approach, x closing) in frame `frame_id`; a robot whose end-effector parent link is
turned against that frame (franka_description's hand closes along y) composes its own mounting
transform. The approach and retreat are along the pose's z, in the same frame. The postures carry the
hand's joint names (with the robot description's prefix, `joint_prefix`) and values from hand_posture.
"""

from __future__ import annotations

import io
import json
from typing import Any

import h5py
import numpy as np
from scipy.spatial.transform import Rotation

from gtp.gripper import Gripper
from gtp.poses import grasp_centres
from service.api.render import gripper_view, object_view
from service.app.grippers import gripper_label, gripper_of_label, resolve_gripper
from service.app.usecases import Service
from service.errors import InvalidInput, NotFound
from service.store import repositories
from service.store.models import ObjectRow

FORMATS = ("json", "acronym", "graspnet", "moveit")

# ACRONYM's names of the hands it simulated; other hands keep gtp's name.
ACRONYM_GRIPPER_TYPES = {"franka": "panda"}

# MoveIt's pick moves the hand in a straight line along the approach before the grasp and back out after
# it, and gives the grasp up when it cannot move min_distance. Far enough for the fingers to come in
# from outside a hand-sized object; the planner shortens the move towards min_distance when blocked.
APPROACH_DESIRED_M = 0.10
APPROACH_MIN_M = 0.05

# Joint limits of the hands' descriptions (franka_description's finger_joint1/2, 0 ... 0.04 m each;
# ros2_robotiq_gripper's robotiq_85_left_knuckle_joint, 0 (open) ... 0.8 rad (closed)).
FRANKA_FINGER_MAX_M = 0.04
ROBOTIQ_KNUCKLE_CLOSED_RAD = 0.8
ROBOTIQ_OPEN_WIDTH_M = 0.085


# ---- loading ------------------------------------------------------------------------------------
def _load(service: Service, object_id: int) -> tuple[ObjectRow, repositories.StoredGrasps, dict[int, int]]:
    with service.db.read() as session:
        row = repositories.get_object(session, object_id)
        if row is None:
            raise NotFound(f"there is no object {object_id}; GET /objects lists the stored ones")
        stored = repositories.object_grasps(session, object_id)
        part_index = {p.id: p.index for p in row.parts}
    return row, stored, part_index


def _kept(stored: repositories.StoredGrasps, gripper: str | None) -> np.ndarray:
    """(k,) bool: the stored grasps planned for the gripper asked for (every one when None)."""
    if gripper is None:
        return np.ones(len(stored), dtype=bool)
    label = gripper_label(resolve_gripper(gripper))
    return np.array([g == label for g in stored.grippers], dtype=bool)


def _posed(stored: repositories.StoredGrasps, kept: np.ndarray) -> tuple[np.ndarray, int]:
    """(k,) bool of the kept grasps with a pose and gripper, and how many kept grasps have none (stored
    before v2)."""
    has_pose = np.isfinite(stored.pose).all(axis=(1, 2)) & np.array(
        [g is not None for g in stored.grippers], dtype=bool
    )
    return kept & has_pose, int((kept & ~has_pose).sum())


def _grippers(labels: list[str | None]) -> dict[str, Gripper]:
    """The Gripper of each distinct stored label (posed grasps always carry one)."""
    return {label: g for label in sorted({x for x in labels if x}) if (g := gripper_of_label(label))}


def _scores(stored: repositories.StoredGrasps) -> np.ndarray:
    """(k,) float robust quality, the antipodal quality where none is stored."""
    robust = stored.robust_quality
    return np.where(np.isfinite(robust), robust, stored.grasps.quality)


# ---- JSON ---------------------------------------------------------------------------------------
def export_json(service: Service, object_id: int, gripper: str | None = None) -> dict[str, Any]:
    """The object and every stored grasp of its parts, v2 fields included (pose null before v2)."""
    row, stored, part_index = _load(service, object_id)
    kept = _kept(stored, gripper)
    g = stored.grasps
    grasps = []
    for i in np.flatnonzero(kept):
        pose = stored.pose[i]
        grasps.append(
            {
                "id": int(stored.ids[i]),
                "part_id": int(stored.part_ids[i]),
                "part_index": part_index[int(stored.part_ids[i])],
                "pose": pose.tolist() if np.isfinite(pose).all() else None,
                "contacts": g.contacts[i].tolist(),
                "normals": g.normals[i].tolist(),
                "width": float(g.width[i]),
                "quality": float(g.quality[i]),
                "robust_quality": None
                if np.isnan(stored.robust_quality[i])
                else float(stored.robust_quality[i]),
                "gripper": gripper_view(stored.grippers[i]),
            }
        )
    return {"object": object_view(row), "grasps": grasps}


# ---- ACRONYM ------------------------------------------------------------------------------------
def mesh_file_name(row: ObjectRow) -> str:
    """The file name the object's mesh is known by: its name with its format's extension."""
    suffix = f".{row.format.lower()}"
    return row.name if row.name.lower().endswith(suffix) else row.name + suffix


def export_acronym(service: Service, object_id: int, gripper: str | None = None) -> bytes:
    """The object's posed grasps as the bytes of an HDF5 file in the ACRONYM layout (module docstring)."""
    row, stored, _ = _load(service, object_id)
    posed, skipped = _posed(stored, _kept(stored, gripper))
    hands = _grippers([label for label, ok in zip(stored.grippers, posed, strict=True) if ok])
    if len(hands) > 1:
        names = ", ".join(sorted(h.name for h in hands.values()))
        raise InvalidInput(
            f"object {object_id} holds grasps for {len(hands)} grippers ({names}) and an ACRONYM file "
            "describes one hand; ask for one with gripper=<preset name or JSON>"
        )
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        f.attrs["producer"] = "gtp"
        f.attrs["skipped_without_pose"] = skipped
        f["object/file"] = mesh_file_name(row)
        f["object/scale"] = 1.0
        f["grasps/transforms"] = stored.pose[posed]
        f["grasps/part_ids"] = stored.part_ids[posed]
        f["grasps/ids"] = stored.ids[posed]
        f["grasps/qualities/gtp/robust_quality"] = np.nan_to_num(stored.robust_quality[posed])
        f["grasps/qualities/gtp/quality"] = stored.grasps.quality[posed]
        f["grasps"].attrs["gripper"] = json.dumps([gripper_view(label) for label in hands])
        hand = next(iter(hands.values()), None)
        if hand is None and gripper is not None:
            hand = resolve_gripper(gripper)
        if hand is not None:
            f["gripper/type"] = ACRONYM_GRIPPER_TYPES.get(hand.name, hand.name)
            f["gripper/configuration"] = np.array([hand.max_opening / 2])
    return buffer.getvalue()


# ---- graspnetAPI --------------------------------------------------------------------------------
GRASPNET_COLUMNS = 17


def graspnet_rows(
    poses: np.ndarray, width: np.ndarray, score: np.ndarray, grippers: list[Gripper], object_id: int
) -> np.ndarray:
    """(k, 17) float32 graspnetAPI GraspGroup rows of k gtp grasps (layout and frame: module docstring).

    poses : (k, 4, 4) float mesh_from_gripper; width, score : (k,) float; grippers : k Grippers
    """
    poses = np.asanyarray(poses, dtype=np.float64)
    k = len(poses)
    rows = np.zeros((k, GRASPNET_COLUMNS), dtype=np.float64)
    if k == 0:
        return rows.astype(np.float32)
    centres = np.zeros((k, 3))
    depth, height = np.zeros(k), np.zeros(k)
    for hand in {id(g): g for g in grippers}.values():
        mine = np.array([g is hand for g in grippers])
        centres[mine] = grasp_centres(hand, poses[mine], width[mine])
        depth[mine] = hand.finger_z[1] - hand.centre_depth
        height[mine] = hand.finger_width
    rotation = poses[:, :3, :3][:, :, [2, 0, 1]]  # (k, 3, 3) columns approach, closing, their cross
    rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3] = score, width, height, depth
    rows[:, 4:13] = rotation.reshape(k, 9)
    rows[:, 13:16] = centres
    rows[:, 16] = object_id
    return rows.astype(np.float32)


def export_graspnet(service: Service, object_id: int, gripper: str | None = None) -> tuple[bytes, int]:
    """The object's posed grasps as the bytes of a graspnetAPI .npy file, and how many had no pose."""
    _, stored, _ = _load(service, object_id)
    posed, skipped = _posed(stored, _kept(stored, gripper))
    labels = [label for label, ok in zip(stored.grippers, posed, strict=True) if ok]
    hands = _grippers(labels)
    rows = graspnet_rows(
        stored.pose[posed],
        stored.grasps.width[posed],
        _scores(stored)[posed],
        [hands[label] for label in labels if label],
        object_id,
    )
    buffer = io.BytesIO()
    np.save(buffer, rows, allow_pickle=False)
    return buffer.getvalue(), skipped


# ---- MoveIt -------------------------------------------------------------------------------------
def hand_posture(gripper_name: str, width: float, prefix: str = "") -> tuple[list[str], list[float]]:
    """The hand's joint names and values at a pad separation, from its robot description.

    franka       : finger_joint1, finger_joint2, prismatic, width / 2 each (finger_joint2 mimics 1)
    robotiq-2f85 : robotiq_85_left_knuckle_joint, the angle of the linkage for the width (the other five
                   joints follow it through their mimic multipliers)
    Other hands have no description in gtp: ([], []). prefix is the robot description's (e.g. "panda_").
    """
    if gripper_name == "franka":
        finger = float(np.clip(width / 2, 0.0, FRANKA_FINGER_MAX_M))
        return [f"{prefix}finger_joint1", f"{prefix}finger_joint2"], [finger, finger]
    if gripper_name == "robotiq-2f85":
        return [f"{prefix}robotiq_85_left_knuckle_joint"], [robotiq_knuckle_angle(width)]
    return [], []


def robotiq_knuckle_angle(width: float) -> float:
    """The 2F-85's knuckle angle (rad) for a pad separation (m): a placeholder, linear between the
    description's limits (0 rad open at 0.085 m, 0.8 rad closed at 0), until the linkage's kinematics
    from the description give the angle of a width."""
    closed = 1.0 - float(np.clip(width / ROBOTIQ_OPEN_WIDTH_M, 0.0, 1.0))
    return ROBOTIQ_KNUCKLE_CLOSED_RAD * closed


def _xyz(v: np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _translation(frame_id: str, direction: np.ndarray) -> dict[str, Any]:
    """A moveit_msgs/GripperTranslation along a unit direction in frame_id."""
    return {
        "direction": {"header": {"frame_id": frame_id}, "vector": _xyz(direction)},
        "desired_distance": APPROACH_DESIRED_M,
        "min_distance": APPROACH_MIN_M,
    }


def _posture(gripper: Gripper, width: float, prefix: str) -> dict[str, Any]:
    """A trajectory_msgs/JointTrajectory of one point: the hand at a pad separation."""
    names, positions = hand_posture(gripper.name, width, prefix)
    return {"joint_names": names, "points": [{"positions": positions}]}


def moveit_grasps(
    ids: np.ndarray,
    poses: np.ndarray,
    width: np.ndarray,
    score: np.ndarray,
    grippers: list[Gripper],
    frame_id: str,
    joint_prefix: str = "",
) -> list[dict[str, Any]]:
    """k moveit_msgs/Grasp-shaped dicts of k grasps (layout: module docstring).

    ids : (k,) int; poses : (k, 4, 4) float mesh_from_gripper; width, score : (k,) float
    """
    poses = np.asanyarray(poses, dtype=np.float64)
    quaternions = Rotation.from_matrix(poses[:, :3, :3]).as_quat(canonical=True) if len(poses) else []
    out = []
    for i, (q, hand) in enumerate(zip(quaternions, grippers, strict=True)):
        q = q / np.linalg.norm(q)
        approach = poses[i, :3, 2]
        out.append(
            {
                "id": str(int(ids[i])),
                "pre_grasp_posture": _posture(hand, hand.max_opening, joint_prefix),
                "grasp_posture": _posture(hand, float(width[i]), joint_prefix),
                "grasp_pose": {
                    "header": {"frame_id": frame_id},
                    "pose": {
                        "position": _xyz(poses[i, :3, 3]),
                        "orientation": {**_xyz(q), "w": float(q[3])},
                    },
                },
                "grasp_quality": float(score[i]),
                "pre_grasp_approach": _translation(frame_id, approach),
                "post_grasp_retreat": _translation(frame_id, -approach),
            }
        )
    return out


def export_moveit(
    service: Service,
    object_id: int,
    gripper: str | None = None,
    frame_id: str | None = None,
    joint_prefix: str = "",
) -> tuple[list[dict[str, Any]], int]:
    """The object's posed grasps as moveit_msgs/Grasp dicts, and how many had no pose.

    frame_id defaults to `object_<id>`: the name a planning scene gives the object's frame.
    """
    _, stored, _ = _load(service, object_id)
    posed, skipped = _posed(stored, _kept(stored, gripper))
    labels = [label for label, ok in zip(stored.grippers, posed, strict=True) if ok]
    hands = _grippers(labels)
    grasps = moveit_grasps(
        stored.ids[posed],
        stored.pose[posed],
        stored.grasps.width[posed],
        _scores(stored)[posed],
        [hands[label] for label in labels if label],
        frame_id or f"object_{object_id}",
        joint_prefix,
    )
    return grasps, skipped
