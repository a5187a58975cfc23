"""Hands from their robot descriptions: links, the kinematic chain with mimic joints, pads and the TCP.

A HandModel is read from a URDF (yourdfpy parses it; gtp computes the forward kinematics itself, so
that a width can be solved for quickly). Everything is expressed in the gripper frame of the API (origin
at the mounting face, z the approach, x the closing direction); `frame` is the rotation that takes the
description's base link frame to it (the Franka Hand's fingers slide along y of its hand link, so its
frame turns the description 90 degrees about z).

One joint drives the hand (`finger_joint`); every other moving joint follows it through its mimic
multiplier and offset. The two pad links carry the pads: the pad face of each is the flat part of its
collision geometry that faces the other pad at the open configuration. The pad separation (`width`) is
the distance between the two faces along x; the TCP is the midpoint of the faces' centres, so on a
linkage hand such as the 2F-85 it moves along z as the hand closes.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

HANDS_DIR = Path(__file__).resolve().parent / "hands"

# How finely the sweep is sampled: no point of any link moves more than this between two samples.
SWEEP_STEP = 0.001


class HandError(ValueError):
    """A hand description that cannot be used; the message says what to change."""


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str  # revolute, continuous, prismatic, fixed
    parent: str
    child: str
    origin: np.ndarray  # (4, 4) parent_from_joint
    axis: np.ndarray  # (3,) unit
    multiplier: float  # q_joint = multiplier * q + offset (1, 0 for the driving joint)
    offset: float
    driven: bool  # moves with the finger joint
    lower: float
    upper: float


@dataclass(frozen=True)
class PadFace:
    """A pad's flat face in its link's frame: centre, inward normal, in-plane axes and half sizes."""

    centre: np.ndarray
    normal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    half_u: float
    half_v: float

    def grid(self, n: int | None = None, spacing: float = 0.0025) -> np.ndarray:
        """(p, 3) points spread evenly over the face, in the link frame, corners included: n x n of them,
        or (default) rows and columns at most `spacing` apart."""
        nu = n or int(np.ceil(2 * self.half_u / spacing)) + 1
        nv = n or int(np.ceil(2 * self.half_v / spacing)) + 1
        a, b = np.meshgrid(np.linspace(-1.0, 1.0, nu) * self.half_u, np.linspace(-1.0, 1.0, nv) * self.half_v)
        return self.centre + a.reshape(-1, 1) * self.u + b.reshape(-1, 1) * self.v


@dataclass(eq=False)
class HandModel:
    """A hand from a URDF: link meshes, the chain, the pads and the width <-> joint mapping.

    links      : link name -> collision mesh in the link frame (links without geometry left out)
    side       : link name -> -1 (moves with the pad at -x), +1 (with the pad at +x) or 0 (still)
    pads       : (left, right) pad link names; left is the pad at -x
    q_open     : joint value at the largest opening; q_closed at the smallest
    """

    name: str
    joints: list[_Joint]
    base_link: str
    finger_joint: str
    frame: np.ndarray
    links: dict[str, trimesh.Trimesh]
    pads: tuple[str, str]
    q_open: float
    q_closed: float
    max_force: float | None = None
    source: str = ""
    side: dict[str, int] = field(default_factory=dict)
    faces: tuple[PadFace, PadFace] | None = None
    _table: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # -- kinematics ------------------------------------------------------------------------------------

    def link_poses(self, q: float) -> dict[str, np.ndarray]:
        """link name -> (4, 4) gripper_from_link at joint value q."""
        poses = {self.base_link: self.frame.copy()}
        for joint in self.joints:  # parents come first (the list is in tree order)
            value = joint.multiplier * q + joint.offset if joint.driven else 0.0
            poses[joint.child] = poses[joint.parent] @ joint.origin @ _motion(joint, value)
        return poses

    def pad_frames(self, q: float) -> tuple[np.ndarray, np.ndarray]:
        """gripper_from_link of the left and right pad links at q."""
        poses = self.link_poses(q)
        return poses[self.pads[0]], poses[self.pads[1]]

    def pad_centres(self, q: float) -> np.ndarray:
        """(2, 3) the two pad faces' centres in the gripper frame at q (left, right)."""
        assert self.faces is not None
        frames = self.pad_frames(q)
        return np.array([(f @ [*p.centre, 1.0])[:3] for f, p in zip(frames, self.faces, strict=True)])

    def width_at(self, q: float) -> float:
        """Pad separation at q: the distance along x between the two pad faces."""
        c = self.pad_centres(q)
        return float(c[1, 0] - c[0, 0])

    def tcp_at(self, q: float) -> np.ndarray:
        """(3,) the TCP (midpoint of the pad faces' centres) in the gripper frame at q."""
        return self.pad_centres(q).mean(axis=0)

    @property
    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, width, tcp depth) sampled densely from open to closed, width decreasing."""
        if self._table is None:
            qs = np.linspace(self.q_open, self.q_closed, 801)
            centres = np.array([self.pad_centres(float(q)) for q in qs])
            self._table = (qs, centres[:, 1, 0] - centres[:, 0, 0], centres[:, :, 2].mean(axis=1))
        return self._table

    @property
    def max_opening(self) -> float:
        return self.width_at(self.q_open)

    @property
    def min_opening(self) -> float:
        return self.width_at(self.q_closed)

    def q_of_width(self, width: np.ndarray | float) -> np.ndarray:
        """Joint values at which the pads are `width` apart (clipped to the range; from the table)."""
        qs, widths, _ = self.table
        w = np.clip(np.asarray(width, dtype=np.float64), widths[-1], widths[0])
        q = np.interp(-w, -widths, qs)
        return q

    def q_of_width_exact(self, width: float) -> float:
        """The joint value for a width to 1e-9 m (bisection on the forward kinematics)."""
        lo, hi = self.q_open, self.q_closed
        target = min(max(width, self.min_opening), self.max_opening)
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if self.width_at(mid) > target:
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    def tcp_depth(self, width: np.ndarray | float) -> np.ndarray:
        """z of the TCP when the pads are `width` apart (the flange pose depends on the width)."""
        qs, widths, depth = self.table
        w = np.clip(np.asarray(width, dtype=np.float64), widths[-1], widths[0])
        return np.interp(-w, -widths, depth)

    def joint_positions(self, width: float) -> dict[str, float]:
        """Every moving joint's value when the pads are `width` apart (for robot messages)."""
        q = self.q_of_width_exact(width)
        out = {self.finger_joint: q}
        for joint in self.joints:
            if joint.driven and joint.name != self.finger_joint:
                out[joint.name] = joint.multiplier * q + joint.offset
        return out

    # -- geometry --------------------------------------------------------------------------------------

    def placed(self, q: float) -> dict[str, trimesh.Trimesh]:
        """link name -> its collision mesh placed in the gripper frame at q."""
        poses = self.link_poses(q)
        return {name: mesh.copy().apply_transform(poses[name]) for name, mesh in self.links.items()}

    def sweep_samples(self, q_from: float, q_to: float) -> np.ndarray:
        """Joint values from q_from to q_to (both included) close enough that no link point moves more
        than SWEEP_STEP between two of them."""
        span = abs(q_to - q_from)
        steps = max(1, int(np.ceil(span * self.reach / SWEEP_STEP)))
        return np.linspace(q_from, q_to, steps + 1)

    @functools.cached_property
    def reach(self) -> float:
        """Largest distance a link point moves per unit of joint value (metres per radian or metre)."""
        q0, q1 = self.q_open, self.q_closed
        a, b = self.placed(q0), self.placed(q0 + 1e-4 * (q1 - q0))
        move = max(float(np.abs(a[n].vertices - b[n].vertices).max()) for n in a)
        return move / (1e-4 * abs(q1 - q0)) * 1.05

    def summary(self) -> dict[str, object]:
        """What GET /grippers shows of the hand's kinematics."""
        return {
            "description": self.source,
            "base_link": self.base_link,
            "finger_joint": self.finger_joint,
            "pad_links": list(self.pads),
            "open": self.q_open,
            "closed": self.q_closed,
            "min_opening": round(self.min_opening, 6),
            "tcp_depth": {
                "open": round(float(self.tcp_depth(self.max_opening)), 6),
                "closed": round(float(self.tcp_depth(self.min_opening)), 6),
            },
            "links": sorted(self.links),
            "max_force": self.max_force,
        }


def _motion(joint: _Joint, value: float) -> np.ndarray:
    out = np.eye(4)
    if joint.kind in ("revolute", "continuous"):
        out[:3, :3] = trimesh.transformations.rotation_matrix(value, joint.axis)[:3, :3]
    elif joint.kind == "prismatic":
        out[:3, 3] = value * joint.axis
    return out


def _mesh_path(filename: str, directory: Path, root: Path) -> Path:
    """The file a URDF's mesh filename names: relative to the URDF's folder, or (for package:// names
    whose package folder is not known) the longest tail of the name found under root."""
    name = filename
    for prefix in ("package://", "file://"):
        if name.startswith(prefix):
            name = name[len(prefix) :]
    top = root.resolve()
    parts = Path(name).parts
    candidates = [directory / name] + [
        base / Path(*parts[i:]) for i in range(len(parts)) for base in (directory, root)
    ]
    for path in candidates:
        resolved = path.resolve()
        if resolved.is_relative_to(top) and resolved.is_file():
            return resolved
    raise HandError(f"the URDF names mesh {filename!r}, which is not in the upload")


def _geometry(collision: object, directory: Path, root: Path | None = None) -> trimesh.Trimesh | None:
    """One collision element of a parsed URDF link as a mesh in the link frame."""
    geometry = collision.geometry  # type: ignore[attr-defined]
    origin = collision.origin if collision.origin is not None else np.eye(4)  # type: ignore[attr-defined]
    if geometry.box is not None:
        mesh = trimesh.creation.box(np.asarray(geometry.box.size, dtype=float))
    elif geometry.cylinder is not None:
        mesh = trimesh.creation.cylinder(geometry.cylinder.radius, geometry.cylinder.length, sections=24)
    elif geometry.sphere is not None:
        mesh = trimesh.creation.icosphere(2, geometry.sphere.radius)
    elif geometry.mesh is not None:
        path = _mesh_path(geometry.mesh.filename, directory, root or directory)
        try:
            loaded = trimesh.load(path, force="mesh")
        except Exception as error:  # noqa: BLE001 - any unreadable mesh is the user's problem to fix
            raise HandError(f"mesh {path.name} could not be read: {error}") from error
        if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
            raise HandError(f"mesh {path.name} holds no triangles")
        mesh = loaded
        if geometry.mesh.scale is not None:
            mesh.apply_scale(np.broadcast_to(np.asarray(geometry.mesh.scale, dtype=float), 3))
    else:
        return None
    return mesh.apply_transform(origin)


def load_hand(
    urdf: Path,
    *,
    name: str,
    base_link: str,
    finger_joint: str,
    pad_links: tuple[str, str],
    q_open: float,
    q_closed: float,
    frame: np.ndarray | None = None,
    max_force: float | None = None,
    source: str = "",
    search_root: Path | None = None,
) -> HandModel:
    """The HandModel of a URDF file whose meshes lie beside it (or under search_root, for package://
    names); HandError says what is wrong."""
    import yourdfpy

    try:
        robot = yourdfpy.URDF.load(
            str(urdf), build_scene_graph=False, load_meshes=False, load_collision_meshes=False
        ).robot
    except Exception as error:  # noqa: BLE001 - yourdfpy raises many kinds on a bad file
        raise HandError(f"the URDF could not be read: {error}") from error
    _check_names(robot, base_link, finger_joint, pad_links, q_open, q_closed)
    joints = _chain(robot, base_link, finger_joint)
    links = _link_meshes(robot, base_link, joints, pad_links, urdf.parent, search_root)
    hand = HandModel(
        name=name,
        joints=joints,
        base_link=base_link,
        finger_joint=finger_joint,
        frame=np.eye(4) if frame is None else np.asarray(frame, dtype=float),
        links=links,
        pads=pad_links,
        q_open=float(q_open),
        q_closed=float(q_closed),
        max_force=max_force,
        source=source,
    )
    _find_pads(hand)
    return hand


def _check_names(
    robot: object,
    base_link: str,
    finger_joint: str,
    pad_links: tuple[str, str],
    q_open: float,
    q_closed: float,
) -> None:
    """HandError unless the links and joint exist and open / closed lie within the joint's limits."""
    link_names = {link.name for link in robot.links}  # type: ignore[attr-defined]
    if base_link not in link_names:
        raise HandError(
            f"base_link {base_link!r} is not a link of the URDF; links: {', '.join(sorted(link_names))}"
        )
    for pad in pad_links:
        if pad not in link_names:
            raise HandError(
                f"pad link {pad!r} is not a link of the URDF; links: {', '.join(sorted(link_names))}"
            )
    by_name = {j.name: j for j in robot.joints}  # type: ignore[attr-defined]
    if finger_joint not in by_name:
        raise HandError(
            f"finger_joint {finger_joint!r} is not a joint of the URDF; joints: {', '.join(sorted(by_name))}"
        )
    driver = by_name[finger_joint]
    if driver.type not in ("revolute", "prismatic", "continuous"):
        raise HandError(f"finger_joint {finger_joint!r} is {driver.type}; it must be revolute or prismatic")
    if driver.limit is not None and driver.type != "continuous":
        lower, upper = float(driver.limit.lower or 0.0), float(driver.limit.upper or 0.0)
        for label, value in (("open", q_open), ("closed", q_closed)):
            if not lower - 1e-9 <= value <= upper + 1e-9:
                raise HandError(
                    f"{label} value {value} of {finger_joint!r} is outside its limits {lower} ... {upper}"
                )
    if q_open == q_closed:
        raise HandError("open and closed must be different joint values")


def _link_meshes(
    robot: object,
    base_link: str,
    joints: list[_Joint],
    pad_links: tuple[str, str],
    directory: Path,
    root: Path | None = None,
) -> dict[str, trimesh.Trimesh]:
    """Each link below base_link with collision geometry: its collision elements as one mesh."""
    links: dict[str, trimesh.Trimesh] = {}
    reached = {base_link} | {j.child for j in joints}
    for link in robot.links:  # type: ignore[attr-defined]
        if link.name not in reached:
            continue
        parts = [m for m in (_geometry(c, directory, root) for c in link.collisions) if m is not None]
        if parts:
            joined = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
            assert isinstance(joined, trimesh.Trimesh)
            links[link.name] = joined
    for pad in pad_links:
        if pad not in reached:
            raise HandError(f"pad link {pad!r} is not attached below base_link {base_link!r}")
        if pad not in links:
            raise HandError(f"pad link {pad!r} has no collision geometry")
    return links


def _chain(robot: object, base_link: str, finger_joint: str) -> list[_Joint]:
    """The joints below base_link in tree order, each knowing whether and how it follows finger_joint."""
    children: dict[str, list[object]] = {}
    for joint in robot.joints:  # type: ignore[attr-defined]
        children.setdefault(joint.parent, []).append(joint)
    out: list[_Joint] = []
    stack = [base_link]
    while stack:
        parent = stack.pop(0)
        for joint in children.get(parent, []):
            mimic = joint.mimic  # type: ignore[attr-defined]
            driven = joint.name == finger_joint or (mimic is not None and mimic.joint == finger_joint)  # type: ignore[attr-defined]
            if mimic is not None and mimic.joint != finger_joint:
                raise HandError(
                    f"joint {joint.name!r} mimics {mimic.joint!r}; only joints that mimic the finger joint "  # type: ignore[attr-defined]
                    "are supported"
                )
            if joint.type not in ("fixed",) and not driven:  # type: ignore[attr-defined]
                raise HandError(
                    f"joint {joint.name!r} moves but neither is the finger joint nor mimics it"  # type: ignore[attr-defined]
                )
            axis = np.asarray(joint.axis if joint.axis is not None else [1.0, 0.0, 0.0], dtype=float)  # type: ignore[attr-defined]
            limit = joint.limit  # type: ignore[attr-defined]
            out.append(
                _Joint(
                    name=joint.name,  # type: ignore[attr-defined]
                    kind=joint.type,  # type: ignore[attr-defined]
                    parent=joint.parent,  # type: ignore[attr-defined]
                    child=joint.child,  # type: ignore[attr-defined]
                    origin=np.asarray(joint.origin if joint.origin is not None else np.eye(4), dtype=float),  # type: ignore[attr-defined]
                    axis=axis / max(np.linalg.norm(axis), 1e-12),
                    multiplier=1.0
                    if mimic is None
                    else float(mimic.multiplier if mimic.multiplier is not None else 1.0),
                    offset=0.0 if mimic is None else float(mimic.offset or 0.0),
                    driven=driven,
                    lower=float(limit.lower) if limit is not None and limit.lower is not None else -np.inf,
                    upper=float(limit.upper) if limit is not None and limit.upper is not None else np.inf,
                )
            )
            stack.append(joint.child)  # type: ignore[attr-defined]
    return out


def _find_pads(hand: HandModel) -> None:
    """Set the hand's pad faces and link sides; HandError when the pads do not face each other along x."""
    q = hand.q_open
    poses = hand.link_poses(q)
    centres = [poses[p][:3, :3] @ hand.links[p].centroid + poses[p][:3, 3] for p in hand.pads]
    gap = centres[1] - centres[0]
    if np.linalg.norm(gap) < 1e-6 or abs(gap[0]) < 0.7 * np.linalg.norm(gap):
        raise HandError(
            "the pad links do not face each other along x of the base link at the open value: the gripper "
            "frame must have x as the closing direction and z as the approach"
        )
    pads = hand.pads if gap[0] > 0 else (hand.pads[1], hand.pads[0])
    hand.pads = pads
    faces = []
    for pad, inward in zip(pads, (1.0, -1.0), strict=True):
        faces.append(_pad_face(hand.links[pad], poses[pad], inward))
    hand.faces = (faces[0], faces[1])
    q_mid = 0.5 * (hand.q_open + hand.q_closed)
    if not hand.width_at(hand.q_closed) < hand.width_at(q_mid) < hand.width_at(hand.q_open):
        raise HandError(
            "the pads do not come closer as the finger joint goes from open to closed; check open and closed"
        )
    # Which pad each moving link travels with: the pad whose side of x = 0 the link stays on.
    moving = _moving_links(hand)
    for name, mesh in hand.links.items():
        if name not in moving:
            hand.side[name] = 0
        else:
            x = (poses[name][:3, :3] @ mesh.centroid + poses[name][:3, 3])[0]
            hand.side[name] = -1 if x < 0 else 1


def _moving_links(hand: HandModel) -> set[str]:
    a, b = hand.link_poses(hand.q_open), hand.link_poses(hand.q_closed)
    return {n for n in hand.links if not np.allclose(a[n], b[n], atol=1e-9)}


def _pad_face(mesh: trimesh.Trimesh, pose: np.ndarray, inward: float) -> PadFace:
    """The flat face of a pad link that faces +x (inward 1) or -x (-1) in the gripper frame, in link frame."""
    normals = mesh.face_normals @ pose[:3, :3].T
    facing = normals[:, 0] * inward > 0.98
    if not facing.any():
        raise HandError("a pad link has no flat face towards the other pad")
    world = mesh.vertices @ pose[:3, :3].T + pose[:3, 3]
    tri = world[mesh.faces]
    x_face = tri[:, :, 0].mean(axis=1)
    # the innermost facing faces (within 0.5 mm of the innermost), weighted by area: the pad surface
    inner = x_face[facing].max() if inward > 0 else x_face[facing].min()
    keep = facing & (np.abs(x_face - inner) <= 5e-4)
    points = tri[keep].reshape(-1, 3)
    lo, hi = points.min(axis=0), points.max(axis=0)
    # the face's centre is its area-weighted centroid (its extent, the bounding rectangle)
    areas = mesh.area_faces[keep]
    middle = (tri[keep].mean(axis=1) * areas[:, None]).sum(axis=0) / max(float(areas.sum()), 1e-18)
    centre_world = np.array([inner, middle[1], middle[2]])
    rot_inv = pose[:3, :3].T
    centre = rot_inv @ (centre_world - pose[:3, 3])
    return PadFace(
        centre=centre,
        normal=rot_inv @ np.array([inward, 0.0, 0.0]),
        u=rot_inv @ np.array([0.0, 1.0, 0.0]),
        v=rot_inv @ np.array([0.0, 0.0, 1.0]),
        half_u=float(hi[1] - lo[1]) / 2,
        half_v=float(hi[2] - lo[2]) / 2,
    )


# -- the presets -----------------------------------------------------------------------------------------

# franka_description's hand link closes along y; the gripper frame closes along x: a turn of -90 degrees
# about z takes the description's y to x (the finger that slides along +y is the pad at +x).
FRANKA_FRAME = trimesh.transformations.rotation_matrix(-np.pi / 2, [0.0, 0.0, 1.0])


@functools.cache
def preset_hand(name: str) -> HandModel:
    """The HandModel of a preset ('franka' or 'robotiq-2f85'), built once per process."""
    if name == "franka":
        return load_hand(
            HANDS_DIR / "franka_hand" / "franka_hand.urdf",
            name="franka",
            base_link="hand",
            finger_joint="finger_joint1",
            pad_links=("leftfinger", "rightfinger"),
            q_open=0.04,
            q_closed=0.0,
            frame=FRANKA_FRAME,
            max_force=70.0,
            source="franka_description (Apache-2.0), franka_hand.xacro",
        )
    if name == "robotiq-2f85":
        return load_hand(
            HANDS_DIR / "robotiq_2f85" / "robotiq_2f85.urdf",
            name="robotiq-2f85",
            base_link="robotiq_85_base_link",
            finger_joint="robotiq_85_left_knuckle_joint",
            pad_links=("robotiq_85_left_finger_tip_link", "robotiq_85_right_finger_tip_link"),
            q_open=0.0,
            q_closed=0.7929,
            max_force=235.0,
            source="ros2_robotiq_gripper robotiq_description (BSD-3-Clause), robotiq_2f_85_macro.urdf.xacro",
        )
    raise KeyError(name)


# -- hands by name, and the hand of a Gripper ------------------------------------------------------------

_REGISTERED: dict[str, HandModel] = {}
# Finds a hand that is neither a preset nor registered here by its name (the service: from its database).
_finder: Callable[[str], HandModel | None] | None = None


def register_hand(hand: HandModel) -> None:
    """Make a user's hand available by its name (gtp.gripper.Gripper.hand) in this process."""
    _REGISTERED[hand.name] = hand


def unregister_hand(name: str) -> None:
    _REGISTERED.pop(name, None)


def set_hand_finder(find: Callable[[str], HandModel | None] | None) -> None:
    """Where hand_named looks for a name that is neither a preset nor registered (None: nowhere)."""
    global _finder
    _finder = find


def hand_named(name: str) -> HandModel:
    """The registered, preset or found hand of that name; HandError when there is none."""
    if name in _REGISTERED:
        return _REGISTERED[name]
    try:
        return preset_hand(name)
    except KeyError:
        pass
    found = _finder(name) if _finder is not None else None
    if found is None:
        raise HandError(f"no hand description named {name!r} is known")
    return found


def _box_joint(
    name: str, parent: str, child: str, axis: tuple[float, float, float], offset: np.ndarray, driven: bool
) -> _Joint:
    origin = np.eye(4)
    origin[:3, 3] = offset
    return _Joint(
        name,
        "prismatic" if driven else "fixed",
        parent,
        child,
        origin,
        np.asarray(axis, float),
        1.0,
        0.0,
        driven,
        0.0,
        np.inf,
    )


@functools.cache
def box_hand(gripper: object) -> HandModel:
    """The HandModel of a box gripper (gtp.gripper.Gripper described by finger and palm boxes)."""
    g = gripper
    t, w, (z0, z1) = g.finger_thickness, g.finger_width, g.finger_z  # type: ignore[attr-defined]
    lo, hi = np.asarray(g.palm_min), np.asarray(g.palm_max)  # type: ignore[attr-defined]
    palm = trimesh.creation.box(hi - lo, trimesh.transformations.translation_matrix((lo + hi) / 2))
    finger = [
        trimesh.creation.box(
            (t, w, z1 - z0), trimesh.transformations.translation_matrix([s * t / 2, 0.0, (z0 + z1) / 2])
        )
        for s in (-1.0, 1.0)
    ]
    joints = [
        _box_joint("left_slide", "palm", "left_finger", (-1.0, 0.0, 0.0), np.zeros(3), True),
        _box_joint("right_slide", "palm", "right_finger", (1.0, 0.0, 0.0), np.zeros(3), True),
    ]
    hand = HandModel(
        name=g.name,  # type: ignore[attr-defined]
        joints=joints,
        base_link="palm",
        finger_joint="left_slide",
        frame=np.eye(4),
        links={"palm": palm, "left_finger": finger[0], "right_finger": finger[1]},
        pads=("left_finger", "right_finger"),
        q_open=g.max_opening / 2,  # type: ignore[attr-defined]
        q_closed=0.0,
        source="box gripper",
    )
    _find_pads(hand)
    # The v2 box form puts the grasp centre at centre_depth: the pad patch is centred there.
    half = max(min(g.centre_depth - z0, z1 - g.centre_depth), 1e-4)  # type: ignore[attr-defined]
    assert hand.faces is not None
    hand.faces = tuple(  # type: ignore[assignment]
        PadFace(np.array([f.centre[0], f.centre[1], g.centre_depth]), f.normal, f.u, f.v, f.half_u, half)  # type: ignore[attr-defined]
        for f in hand.faces
    )
    hand._table = None
    return hand


def hand_of(gripper: object) -> HandModel:
    """The HandModel a Gripper stands for: its named description, or its boxes."""
    name = getattr(gripper, "hand", None)
    return hand_named(name) if name else box_hand(gripper)


def approach_width(gripper: object, hand: HandModel | None = None) -> float:
    """The pad separation the hand approaches with (API v3 `opening`): the gripper's max_opening, at most
    the hand's own largest opening."""
    hand = hand or hand_of(gripper)
    return min(float(gripper.max_opening), hand.max_opening)  # type: ignore[attr-defined]


def approach_q(gripper: object, hand: HandModel | None = None) -> float:
    """The joint value the hand approaches with: the gripper's max_opening (a preset's opening may have
    been narrowed by gripper_width), at most the hand's own largest opening."""
    hand = hand or hand_of(gripper)
    width = approach_width(gripper, hand)
    return float(hand.q_of_width(width)) if width < hand.max_opening else hand.q_open
