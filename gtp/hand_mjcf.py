"""MJCF (MuJoCo's model format) of a real hand, generated from its published robot description.

The hand descriptions are the upstream xacro files and collision meshes (franka_description's
`franka_hand.xacro` and `collision/hand.stl`), read from HANDS_DIR. This module reads the link collision
geometry, the joint origins, axes, limits and mimic relations from the xacro and writes a MuJoCo body
tree of them; it does not run xacro (the files use only constant properties and `${...}` arithmetic).

Frame: the hand's root body is the gtp / ACRONYM gripper frame (z approach, x closing, origin at the
mounting face). franka_description's hand link closes along its y axis; it hangs under the root body in the
frame gtp.hand gives it (gtp.hand.FRANKA_FRAME: turned -90 degrees about z, hand link y = gripper +x), so the
finger at gripper -x is the same link in the trial as in gtp's sweep, contacts and exports.

The model a `HandModel` carries:
- `hand_body`: the gripper-frame body (the caller gives it a free joint and drives it);
- `finger_joints`: the two prismatic finger joints, open at `open_position`, closed at `closed_position`;
  the second follows the first by an equality constraint (the xacro's mimic);
- `finger_bodies`: the two finger bodies (their collision boxes touch the object);
- the MJCF text of the hand's assets and bodies, to splice into a world.
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from gtp.hand import FRANKA_FRAME

# Where the upstream hand descriptions live (one folder per hand, as in their repositories).
HANDS_DIR = Path(os.environ.get("GTP_HANDS_DIR", str(Path(__file__).resolve().parent / "hands")))

# Masses (kg) of the Franka Hand's links: the hand about 0.73, each finger about 0.015 (franka_description's
# inertials); they matter little, since the trial drives the hand on a trajectory.
_FRANKA_HAND_MASS = 0.73
_FRANKA_FINGER_MASS = 0.015
# Inertia (kg) the finger drive adds to each finger joint (motor and spindle, reflected as armature): not
# in the description; its order of magnitude matters (a 15 g finger pushed by 70 N is not a stiff jaw).
_FRANKA_DRIVE_INERTIA = 0.5


class HandUnavailable(RuntimeError):
    """The hand's description files are not where HANDS_DIR says."""


@dataclass(frozen=True)
class HandModel:
    """A hand as MJCF pieces plus the names the trial needs (module docstring)."""

    name: str
    assets: str
    body: str
    equality: str
    exclude: str
    hand_body: str
    finger_bodies: tuple[str, str]
    finger_joints: tuple[str, str]
    open_position: float
    closed_position: float
    tcp_depth: float

    @property
    def max_opening(self) -> float:
        """Distance between the pads when open."""
        return 2 * abs(self.open_position - self.closed_position)


_EXPR = re.compile(r"\$\{([^}]*)\}")


def _value(text: str) -> str:
    """A xacro attribute with its `${...}` arithmetic evaluated (pi and numbers only; prefixes dropped)."""

    def evaluate(match: re.Match[str]) -> str:
        expr = match.group(1)
        if not re.fullmatch(r"[-+*/(). 0-9epi]*", expr.replace("pi", "p")):
            return ""  # a name prefix such as ${ee_prefix}
        return repr(float(eval(expr, {"__builtins__": {}}, {"pi": math.pi})))  # noqa: S307

    return _EXPR.sub(evaluate, text)


def _floats(text: str | None, default: str = "0 0 0") -> np.ndarray:
    return np.array([float(v) for v in _value(text or default).split()], dtype=np.float64)


def _quat(rpy: np.ndarray) -> np.ndarray:
    """MuJoCo (w, x, y, z) quaternion of URDF roll-pitch-yaw (fixed axes x, y, z)."""
    x, y, z, w = Rotation.from_euler("xyz", rpy).as_quat()
    return np.array([w, x, y, z])


def _wxyz(matrix: np.ndarray) -> np.ndarray:
    """MuJoCo (w, x, y, z) quaternion of a rotation matrix."""
    x, y, z, w = Rotation.from_matrix(matrix).as_quat()
    return np.array([w, x, y, z])


def _fmt(values: np.ndarray) -> str:
    return " ".join(f"{v:.9g}" for v in np.asarray(values, dtype=np.float64).ravel())


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _find(root: ET.Element, kind: str, suffix: str) -> ET.Element:
    for element in root.iter():
        if _local(element.tag) == kind and _value(element.get("name", "")).endswith(suffix):
            return element
    raise HandUnavailable(f"no {kind} named *{suffix} in the hand description")


def franka_hand(hands_dir: Path | None = None) -> HandModel:
    """The Franka Hand from franka_description's franka_hand.xacro and collision/hand.stl."""
    folder = (hands_dir or HANDS_DIR) / "franka_hand"
    xacro, stl = folder / "franka_hand.xacro", folder / "collision" / "hand.stl"
    if not xacro.exists() or not stl.exists():
        raise HandUnavailable(
            f"the Franka Hand description is not in {folder} (franka_hand.xacro, collision/hand.stl); "
            "set GTP_HANDS_DIR to the folder holding franka_hand/"
        )
    root = ET.parse(xacro).getroot()
    tcp = 0.1034
    for element in root.iter():
        if _local(element.tag) == "macro":
            match = re.search(r"tcp_xyz:='([^']*)'", element.get("params", ""))
            if match:
                tcp = float(match.group(1).split()[2])
    fingers, joints = [], []
    for side, joint_suffix in (("leftfinger", "finger_joint1"), ("rightfinger", "finger_joint2")):
        link, joint = _find(root, "link", side), _find(root, "joint", joint_suffix)
        origin, axis = joint.find("origin"), joint.find("axis")
        limit = joint.find("limit")
        if origin is None or axis is None or limit is None:
            raise HandUnavailable(f"joint {joint_suffix} lacks its origin, axis or limit")
        lower, upper = float(_value(limit.get("lower", "0"))), float(_value(limit.get("upper", "0")))
        boxes = []
        for collision in link:
            if _local(collision.tag) != "collision":
                continue
            box = collision.find("geometry/box")
            place = collision.find("origin")
            if box is None:
                continue
            xyz = _floats(None if place is None else place.get("xyz"))
            rpy = _floats(None if place is None else place.get("rpy"))
            half = _floats(box.get("size")) / 2
            place_attrs = f'pos="{_fmt(xyz)}" quat="{_fmt(_quat(rpy))}"'
            boxes.append(f'<geom class="pad" type="box" size="{_fmt(half)}" {place_attrs}/>')
        name = f"franka_{side}"
        joints.append(f"franka_{joint_suffix}")
        fingers.append(
            f'<body name="{name}" pos="{_fmt(_floats(origin.get("xyz")))}" '
            f'quat="{_fmt(_quat(_floats(origin.get("rpy"))))}">'
            f'<inertial pos="0 0.01 0.03" mass="{_FRANKA_FINGER_MASS}" diaginertia="3e-6 3e-6 1e-6"/>'
            f'<joint name="franka_{joint_suffix}" type="slide" axis="{_fmt(_floats(axis.get("xyz")))}" '
            f'range="{lower:.9g} {upper:.9g}" damping="0.3" armature="{_FRANKA_DRIVE_INERTIA}"/>'
            + "".join(boxes)
            + "</body>"
        )
        mimic = joint.find("mimic")
        if side == "rightfinger" and mimic is None:
            raise HandUnavailable("finger_joint2 of the Franka Hand should mimic finger_joint1")
    # The hand link in gtp.hand's frame under the gripper frame; the finger sliding along the hand link's +y
    # is the one at gripper +x (finger_bodies lists the -x finger first).
    turn = _fmt(_wxyz(FRANKA_FRAME[:3, :3]))
    left_at_plus_x = (FRANKA_FRAME[:3, :3] @ [0.0, 1.0, 0.0])[0] > 0
    left, right = "franka_leftfinger", "franka_rightfinger"
    order = (right, left) if left_at_plus_x else (left, right)
    body = (
        '<body name="franka_gripper">'
        f'<inertial pos="0 0 0.03" mass="{_FRANKA_HAND_MASS}" diaginertia="2.5e-3 2.5e-3 1.7e-3"/>'
        f'<body name="franka_hand" pos="{_fmt(FRANKA_FRAME[:3, 3])}" quat="{turn}">'
        '<geom class="palm" type="mesh" mesh="franka_hand_collision"/>' + "".join(fingers) + "</body></body>"
    )
    return HandModel(
        name="franka",
        assets=f'<mesh name="franka_hand_collision" file="{stl}"/>',
        body=body,
        equality=f'<joint joint1="{joints[1]}" joint2="{joints[0]}" polycoef="0 1 0 0 0"/>',
        exclude=(
            '<exclude body1="franka_hand" body2="franka_leftfinger"/>'
            '<exclude body1="franka_hand" body2="franka_rightfinger"/>'
            '<exclude body1="franka_leftfinger" body2="franka_rightfinger"/>'
        ),
        hand_body="franka_gripper",
        finger_bodies=order,
        finger_joints=(joints[0], joints[1]),
        open_position=upper,
        closed_position=lower,
        tcp_depth=tcp,
    )


# The hands this module can build, by gtp's preset name.
HANDS = {"franka": franka_hand}


def hand_model(name: str, hands_dir: Path | None = None) -> HandModel:
    """The HandModel of a preset name; ValueError for a hand this module cannot build."""
    try:
        build = HANDS[name]
    except KeyError:
        raise ValueError(
            f"the MuJoCo trial has a model of {', '.join(sorted(HANDS))} only, not {name!r}"
        ) from None
    return build(hands_dir)
