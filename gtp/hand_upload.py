"""A user's hand from an archive: a zip holding a URDF and its meshes, and the JSON that names its parts.

The JSON (API.md, Grippers v3): `name`, `base_link`, `finger_joint`, `pad_links` [left, right], `open` and
`closed` (the finger joint's values at the largest and smallest opening), optionally `max_force` (N) and
`frame` (4x4 rows, gripper_from_base_link, when the URDF's base link does not already close along x and
approach along z). read_hand_archive checks the archive and the JSON, unpacks into a temporary folder and
builds the HandModel there; envelope_gripper gives the box envelope that stands for the hand where only
its rough size matters (a Gripper whose `hand` names the model).
"""

from __future__ import annotations

import io
import math
import re
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from gtp.gripper import PRESETS, Gripper, GripperError
from gtp.hand import HandError, HandModel, load_hand

# A name is used as `gripper=<name>` in forms and in stored grasp labels.
NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,62}$")
SPEC_KEYS = ("name", "base_link", "finger_joint", "pad_links", "open", "closed", "max_force", "frame")


@dataclass(frozen=True)
class ArchiveLimits:
    """What an uploaded hand may hold: compressed bytes, unpacked bytes and number of files."""

    max_bytes: int = 32 * 1024 * 1024
    max_unpacked: int = 128 * 1024 * 1024
    max_files: int = 256


@dataclass(frozen=True)
class HandSpec:
    """The checked JSON of an uploaded hand."""

    name: str
    base_link: str
    finger_joint: str
    pad_links: tuple[str, str]
    q_open: float
    q_closed: float
    max_force: float | None = None
    frame: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "base_link": self.base_link,
            "finger_joint": self.finger_joint,
            "pad_links": list(self.pad_links),
            "open": self.q_open,
            "closed": self.q_closed,
            **({"max_force": self.max_force} if self.max_force is not None else {}),
            **({"frame": self.frame.tolist()} if self.frame is not None else {}),
        }


def parse_spec(data: Any) -> HandSpec:
    """The HandSpec of the JSON sent with a hand; HandError names the first field to change."""
    if not isinstance(data, Mapping):
        raise HandError(f"the hand's description must be a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise HandError(f"unknown keys {', '.join(unknown)}; expected: {', '.join(SPEC_KEYS)}")
    missing = [k for k in SPEC_KEYS[:6] if k not in data]
    if missing:
        raise HandError(f"the hand's description is missing {', '.join(missing)}")
    name = data["name"]
    if not isinstance(name, str) or not NAME_PATTERN.match(name):
        raise HandError(
            f"name {name!r} must be 1-63 lower-case letters, digits, '-', '_' or '.', starting with a letter "
            "or digit"
        )
    if name in PRESETS:
        raise HandError(f"name {name!r} is a preset's; choose another name")
    texts = {}
    for key in ("base_link", "finger_joint"):
        if not isinstance(data[key], str) or not data[key]:
            raise HandError(f"{key} must be the name of a {key.split('_')[1]} of the URDF, got {data[key]!r}")
        texts[key] = data[key]
    pads = data["pad_links"]
    if (
        not isinstance(pads, list | tuple)
        or len(pads) != 2
        or not all(isinstance(p, str) and p for p in pads)
    ):
        raise HandError(f"pad_links must be a list of two link names [left, right], got {pads!r}")
    if pads[0] == pads[1]:
        raise HandError("pad_links must name two different links")
    numbers = {k: _number(data, k) for k in ("open", "closed")}
    force = None if data.get("max_force") is None else _number(data, "max_force")
    if force is not None and force <= 0:
        raise HandError(f"max_force must be a positive number of newtons, got {force}")
    return HandSpec(
        name=name,
        base_link=texts["base_link"],
        finger_joint=texts["finger_joint"],
        pad_links=(pads[0], pads[1]),
        q_open=numbers["open"],
        q_closed=numbers["closed"],
        max_force=force,
        frame=_frame(data.get("frame")),
    )


def _number(data: Mapping[str, Any], key: str) -> float:
    value = data[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise HandError(f"{key} must be a finite number, got {value!r}")
    return float(value)


def _frame(value: Any) -> np.ndarray | None:
    if value is None:
        return None
    try:
        frame = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        frame = np.zeros(0)
    if frame.shape != (4, 4) or not np.isfinite(frame).all():
        raise HandError("frame must be a 4x4 matrix (rows) of finite numbers: gripper_from_base_link")
    rotation = frame[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) or np.linalg.det(rotation) < 0:
        raise HandError("frame's rotation is not a proper rotation (orthonormal, determinant +1)")
    if not np.allclose(frame[3], [0.0, 0.0, 0.0, 1.0]):
        raise HandError("frame's last row must be 0 0 0 1")
    return frame


def read_hand_archive(data: bytes, spec: HandSpec, limits: ArchiveLimits | None = None) -> HandModel:
    """The HandModel of a zip holding one URDF and the meshes it names; HandError says what is wrong."""
    limits = limits or ArchiveLimits()
    if len(data) > limits.max_bytes:
        raise HandError(f"the archive is {len(data)} bytes, over the limit of {limits.max_bytes}")
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as error:
        raise HandError(f"the archive is not a zip file ({error}); zip the URDF with its meshes") from error
    with archive, tempfile.TemporaryDirectory(prefix="gtp-hand-") as folder:
        root = Path(folder)
        urdfs = _unpack(archive, root, limits)
        if not urdfs:
            raise HandError("the archive holds no .urdf file")
        if len(urdfs) > 1:
            raise HandError(f"the archive holds {len(urdfs)} .urdf files ({', '.join(urdfs)}); send one")
        return load_hand(
            root / urdfs[0],
            name=spec.name,
            base_link=spec.base_link,
            finger_joint=spec.finger_joint,
            pad_links=spec.pad_links,
            q_open=spec.q_open,
            q_closed=spec.q_closed,
            frame=spec.frame,
            max_force=spec.max_force,
            source=f"uploaded URDF {PurePosixPath(urdfs[0]).name}",
            search_root=root,
        )


def _unpack(archive: zipfile.ZipFile, root: Path, limits: ArchiveLimits) -> list[str]:
    """Unpack the archive's files under root (refusing paths that leave it); the URDFs' paths."""
    members = [m for m in archive.infolist() if not m.is_dir()]
    if len(members) > limits.max_files:
        raise HandError(f"the archive holds {len(members)} files, over the limit of {limits.max_files}")
    declared = sum(m.file_size for m in members)
    if declared > limits.max_unpacked:
        raise HandError(f"the archive unpacks to {declared} bytes, over the limit of {limits.max_unpacked}")
    urdfs, written = [], 0
    for member in members:
        path = PurePosixPath(member.filename.replace("\\", "/"))
        if path.is_absolute() or ".." in path.parts or not path.parts:
            raise HandError(f"the archive's file {member.filename!r} has a path that leaves the archive")
        if path.parts[0] == "__MACOSX":
            continue
        target = root.joinpath(*path.parts)
        target.parent.mkdir(parents=True, exist_ok=True)
        with archive.open(member) as source, target.open("wb") as sink:
            while chunk := source.read(1 << 20):
                written += len(chunk)
                if written > limits.max_unpacked:  # a header that understates its size
                    raise HandError(f"the archive unpacks to over {limits.max_unpacked} bytes")
                sink.write(chunk)
        if path.suffix.lower() == ".urdf":
            urdfs.append(str(path))
    return sorted(urdfs)


def envelope_gripper(hand: HandModel) -> Gripper:
    """The box envelope of a hand at its largest opening, standing for it where only the rough size is
    used; its `hand` names the model, which decides collision and contacts."""
    placed = hand.placed(hand.q_open)
    pads = [placed[p] for p in hand.pads]
    still = [m for n, m in placed.items() if hand.side.get(n, 0) == 0] or pads
    palm_lo = np.min([m.bounds[0] for m in still], axis=0)
    palm_hi = np.max([m.bounds[1] for m in still], axis=0)
    pad_lo = np.min([m.bounds[0] for m in pads], axis=0)
    pad_hi = np.max([m.bounds[1] for m in pads], axis=0)
    centre = float(hand.tcp_depth(hand.max_opening))
    z0, z1 = min(float(pad_lo[2]), centre - 1e-4), max(float(pad_hi[2]), centre + 1e-4)
    # the palm box stops short of the grasp centre, as the box form requires
    palm_hi[2] = min(float(palm_hi[2]), centre - 1e-3)
    palm_lo = np.minimum(palm_lo, palm_hi - 1e-3)
    thickness = max(float(pad_hi[0] - pad_lo[0]) / 2 - hand.max_opening / 2, 1e-3)
    try:
        return Gripper(
            name=hand.name,
            max_opening=round(hand.max_opening, 6),
            finger_thickness=round(thickness, 6),
            finger_width=round(max(float(pad_hi[1] - pad_lo[1]), 1e-3), 6),
            finger_z=(round(z0, 6), round(z1, 6)),
            palm_min=tuple(round(float(v), 6) for v in palm_lo),  # type: ignore[arg-type]
            palm_max=tuple(round(float(v), 6) for v in palm_hi),  # type: ignore[arg-type]
            centre_depth=round(centre, 6),
            hand=hand.name,
        )
    except GripperError as error:
        raise HandError(f"the hand's envelope is not a usable gripper: {error}") from error
