"""Parallel-jaw grippers as values: presets, the JSON form of a box hand, and the hand model behind each.

Gripper frame (API.md, the ACRONYM / graspnet convention): origin at the hand's flange, z is the approach
direction, x the closing direction, y = z x x. The jaws close symmetrically about the z axis: at opening w
the inner faces of the fingers sit at x = -w/2 and x = +w/2. The grasp centre, midway between the pads,
is at (0, 0, centre_depth).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from gtp import tol


class GripperError(ValueError):
    """A gripper description a user sent is not usable; the message says what to change."""


# Keys of the JSON form, in the order to_dict writes them.
_KEYS = (
    "name",
    "max_opening",
    "finger_thickness",
    "finger_width",
    "finger_z",
    "palm_min",
    "palm_max",
    "centre_depth",
)
# Optional key: the robot description the hand is modelled by (a preset's or a registered URDF hand's name).
_HAND_KEY = "hand"


@dataclass(frozen=True)
class Gripper:
    """A parallel-jaw gripper: two finger boxes and a palm box in the gripper frame, lengths in metres.

    max_opening      : largest distance between the fingers' inner faces
    finger_thickness : finger box size along x (closing direction)
    finger_width     : finger box size along y, centred on y = 0
    finger_z         : (z_lo, z_hi) span of the finger boxes along the approach axis
    palm_min/max     : (3,) opposite corners of the palm box
    centre_depth     : z of the grasp centre (midway between the pads); must lie in the finger span
    """

    name: str
    max_opening: float
    finger_thickness: float
    finger_width: float
    finger_z: tuple[float, float]
    palm_min: tuple[float, float, float]
    palm_max: tuple[float, float, float]
    centre_depth: float
    hand: str | None = None

    def __post_init__(self) -> None:
        _validate(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Gripper:
        """The Gripper a JSON object describes (keys as in to_dict); GripperError says what is wrong."""
        if not isinstance(data, Mapping):
            raise GripperError(f"a gripper must be a JSON object or a preset name, got {type(data).__name__}")
        missing = [k for k in _KEYS if k != "name" and k not in data]
        if missing:
            raise GripperError(
                f"the gripper is missing {', '.join(missing)}; expected keys: {', '.join(_KEYS)}"
            )
        unknown = sorted(set(data) - set(_KEYS) - {_HAND_KEY})
        if unknown:
            raise GripperError(f"unknown gripper keys {', '.join(unknown)}; expected: {', '.join(_KEYS)}")
        return cls(
            name=str(data.get("name", "custom")),
            max_opening=_number(data, "max_opening"),
            finger_thickness=_number(data, "finger_thickness"),
            finger_width=_number(data, "finger_width"),
            finger_z=_vector(data, "finger_z", 2),  # type: ignore[arg-type]
            palm_min=_vector(data, "palm_min", 3),  # type: ignore[arg-type]
            palm_max=_vector(data, "palm_max", 3),  # type: ignore[arg-type]
            centre_depth=_number(data, "centre_depth"),
            hand=_hand_name(data.get(_HAND_KEY)),
        )

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: every key from_dict reads."""
        return {
            "name": self.name,
            "max_opening": self.max_opening,
            "finger_thickness": self.finger_thickness,
            "finger_width": self.finger_width,
            "finger_z": list(self.finger_z),
            "palm_min": list(self.palm_min),
            "palm_max": list(self.palm_max),
            "centre_depth": self.centre_depth,
            **({_HAND_KEY: self.hand} if self.hand else {}),
        }

    def with_opening(self, max_opening: float) -> Gripper:
        """The same hand with another largest opening (API.md: `gripper_width` overrides the preset's)."""
        data = self.to_dict()
        data["max_opening"] = float(max_opening)
        return Gripper.from_dict(data)

    def collision_geometry(self, opening: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(3, 3) float box extents and (3, 4, 4) float gripper_from_box transforms at an opening.

        Rows: finger at -x, finger at +x, palm. opening defaults to max_opening.
        """
        w = self.max_opening if opening is None else float(opening)
        if not 0.0 <= w <= self.max_opening + tol.TINY:
            raise GripperError(f"opening {w} is outside 0 ... max_opening {self.max_opening}")
        z_lo, z_hi = self.finger_z
        lo, hi = np.asarray(self.palm_min), np.asarray(self.palm_max)
        x_finger = w / 2 + self.finger_thickness / 2
        extents = np.array(
            [
                [self.finger_thickness, self.finger_width, z_hi - z_lo],
                [self.finger_thickness, self.finger_width, z_hi - z_lo],
                hi - lo,
            ]
        )
        centres = np.array(
            [[-x_finger, 0.0, (z_lo + z_hi) / 2], [x_finger, 0.0, (z_lo + z_hi) / 2], (lo + hi) / 2]
        )
        transforms = np.tile(np.eye(4), (3, 1, 1))
        transforms[:, :3, 3] = centres
        return extents, transforms

    def collision_meshes(self, opening: float | None = None) -> list[trimesh.Trimesh]:
        """The boxes of collision_geometry as trimesh boxes in the gripper frame (fingers, then palm)."""
        extents, transforms = self.collision_geometry(opening)
        return [trimesh.creation.box(e, t) for e, t in zip(extents, transforms, strict=True)]

    def between_pads(self, points: np.ndarray) -> np.ndarray:
        """(m,) bool: (m, 3) points in the gripper frame lie between the open finger pads.

        Inside the pads' y width and z span, and within the largest opening along x.
        """
        points = np.asanyarray(points, dtype=np.float64)
        slack = tol.GEOMETRY_SLACK
        return (
            (np.abs(points[:, 0]) <= self.max_opening / 2 + slack)
            & (np.abs(points[:, 1]) <= self.finger_width / 2 + slack)
            & (points[:, 2] >= self.finger_z[0] - slack)
            & (points[:, 2] <= self.finger_z[1] + slack)
        )


def _hand_name(value: Any) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise GripperError(f"gripper hand must be the name of a hand description, got {value!r}")
    return value


def _number(data: Mapping[str, Any], key: str) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise GripperError(f"gripper {key} must be a number in metres, got {value!r}")
    return float(value)


def _vector(data: Mapping[str, Any], key: str, size: int) -> tuple[float, ...]:
    value = data[key]
    if not isinstance(value, list | tuple) or len(value) != size:
        raise GripperError(f"gripper {key} must be a list of {size} numbers in metres, got {value!r}")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in value):
        raise GripperError(f"gripper {key} must hold numbers only, got {value!r}")
    return tuple(float(v) for v in value)


def _validate(g: Gripper) -> None:
    """Raise GripperError naming the first field that does not describe a real hand."""
    numbers = [g.max_opening, g.finger_thickness, g.finger_width, g.centre_depth, *g.finger_z]
    numbers += [*g.palm_min, *g.palm_max]
    if not all(math.isfinite(v) for v in numbers):
        raise GripperError(f"gripper {g.name!r} has a non-finite dimension; every length must be a number")
    for key in ("max_opening", "finger_thickness", "finger_width"):
        if getattr(g, key) <= 0:
            raise GripperError(f"gripper {key} must be positive, got {getattr(g, key)}")
    if len(g.finger_z) != 2 or g.finger_z[0] >= g.finger_z[1]:
        raise GripperError(f"gripper finger_z must be [z_lo, z_hi] with z_lo < z_hi, got {list(g.finger_z)}")
    if (
        len(g.palm_min) != 3
        or len(g.palm_max) != 3
        or any(a >= b for a, b in zip(g.palm_min, g.palm_max, strict=True))
    ):
        raise GripperError("gripper palm_min must be below palm_max on every axis (x, y, z)")
    if not g.finger_z[0] <= g.centre_depth <= g.finger_z[1]:
        raise GripperError(
            f"gripper centre_depth {g.centre_depth} must lie within the finger span {list(g.finger_z)}, "
            "or the pads could never hold the grasp centre"
        )
    if g.palm_max[2] >= g.centre_depth:
        # Everything between the pads would sit inside the palm.
        raise GripperError(
            f"gripper palm reaches z = {g.palm_max[2]}, at or past the grasp centre "
            f"(centre_depth {g.centre_depth}); the palm top must lie below the grasp centre"
        )


# The presets are modelled by their robot descriptions (gtp.hand: every link's collision geometry, the
# joints with their mimic multipliers, the pads): collision along the closing sweep and the pad contacts
# come from there. The box numbers below are the v2 envelope of each hand, kept for the JSON form and for
# code that only needs a hand's rough size (the knowledge features, the box model of the PyBullet trial).
FRANKA = Gripper(
    name="franka",
    max_opening=0.080,
    finger_thickness=0.0265,
    finger_width=0.021,
    finger_z=(0.0585, 0.1122),
    palm_min=(-0.100, -0.0316, -0.026),
    palm_max=(0.104, 0.0316, 0.066),
    centre_depth=0.1034,
    hand="franka",
)

ROBOTIQ_2F85 = Gripper(
    name="robotiq-2f85",
    max_opening=0.085,
    finger_thickness=0.010,
    finger_width=0.022,
    finger_z=(0.100, 0.150),
    palm_min=(-0.0455, -0.0325, 0.0),
    palm_max=(0.0455, 0.0325, 0.100),
    centre_depth=0.130,
    hand="robotiq-2f85",
)

PRESETS: dict[str, Gripper] = {g.name: g for g in (FRANKA, ROBOTIQ_2F85)}
# API.md: the default when no `gripper` is given, so v1 clients see the same 0.085 opening.
DEFAULT_GRIPPER = "robotiq-2f85"


# Named grippers beyond the presets (a user's hand from its URDF): the function that finds one by name,
# set by whoever keeps them (the service keeps them in its database); None knows none.
_named: Callable[[str], Gripper | None] | None = None


def set_named_grippers(find: Callable[[str], Gripper | None] | None) -> None:
    """Where get_gripper looks up a name that is not a preset (None: presets only)."""
    global _named
    _named = find


def get_gripper(spec: str | Mapping[str, Any] | Gripper | None = None) -> Gripper:
    """The Gripper a preset name, a known hand's name, a JSON object or None (the default preset) names."""
    if spec is None:
        return PRESETS[DEFAULT_GRIPPER]
    if isinstance(spec, Gripper):
        return spec
    if isinstance(spec, str):
        if spec in PRESETS:
            return PRESETS[spec]
        found = _named(spec) if _named is not None else None
        if found is None:
            raise GripperError(
                f"unknown gripper {spec!r}; presets: {', '.join(sorted(PRESETS))}, "
                "or the name of a stored hand"
            )
        return found
    return Gripper.from_dict(spec)
