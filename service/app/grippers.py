"""The gripper a request names: a preset or a JSON object, with `gripper_width` overriding its opening.

Stored grasps carry a label of the gripper they were planned for: the preset's name when the gripper is
a preset exactly, else the gripper's JSON (a preset whose opening was overridden is stored as JSON too).
"""

from __future__ import annotations

import hashlib
import json
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.exc import IntegrityError

from gtp.gripper import PRESETS, Gripper, GripperError, get_gripper, set_named_grippers
from gtp.hand import HandError, HandModel, hand_named, register_hand, set_hand_finder, unregister_hand
from gtp.hand_upload import ArchiveLimits, envelope_gripper, parse_spec, read_hand_archive
from gtp.jsonlimits import JsonLimits
from service.api.jsonin import parse_json
from service.errors import Conflict, InvalidInput, NotFound
from service.store import Database, hands

# A gripper's JSON object is a few hundred bytes; this is room for any real one.
MAX_GRIPPER_JSON_BYTES = 64 * 1024


def resolve_gripper(
    spec: str | Gripper | None = None, width: float | None = None, limits: JsonLimits | None = None
) -> Gripper:
    """The Gripper of a form field (preset name, JSON object text, or None: the default preset).

    width, when given, overrides its largest opening. A bad description is InvalidInput (422) with
    gtp's sentence saying what to change; JSON past the limits (service.api.jsonin) is refused the same way.
    """
    parsed = None if isinstance(spec, Gripper) else _parsed(spec, limits)
    try:
        gripper = spec if isinstance(spec, Gripper) else get_gripper(parsed)
        return gripper if width is None else gripper.with_opening(width)
    except GripperError as error:
        raise InvalidInput(str(error)) from error


def _parsed(spec: str | None, limits: JsonLimits | None) -> str | dict[str, Any] | None:
    """None, a preset name, or the JSON object a field's text holds."""
    if spec is None or not spec.strip():
        return None
    text = spec.strip()
    if not text.startswith("{"):
        return text
    hint = f"send a preset name ({', '.join(sorted(PRESETS))}) or a JSON object as GET /grippers shows"
    if len(text) > MAX_GRIPPER_JSON_BYTES:
        raise InvalidInput(
            f"field 'gripper' is {len(text)} characters, over the limit of {MAX_GRIPPER_JSON_BYTES} "
            f"for a gripper; {hint}"
        )
    return parse_json(text, "gripper", limits, hint)  # type: ignore[no-any-return]


def gripper_label(gripper: Gripper) -> str:
    """What a stored grasp records of its gripper: a preset's name, or the gripper's JSON."""
    if PRESETS.get(gripper.name) == gripper:
        return gripper.name
    return json.dumps(gripper.to_dict(), sort_keys=True)


def gripper_of_label(label: str | None) -> Gripper | None:
    """The Gripper a stored label names, None for grasps stored before v2."""
    if label is None:
        return None
    return get_gripper(json.loads(label) if label.startswith("{") else label)


# ---- users' hands (POST /grippers) ------------------------------------------------------------------


@dataclass(frozen=True)
class _Built:
    sha256: str
    hand: HandModel
    gripper: Gripper


class StoredHands:
    """Users' hands kept in the database and built into models in this process when first named.

    Every lookup of a name reads the stored digest, so a hand deleted or replaced through another replica
    is noticed at the next request that names it; the model is rebuilt only when the digest changed.
    """

    def __init__(self, db: Database, limits: ArchiveLimits | None = None):
        self.db = db
        self.limits = limits or ArchiveLimits()
        self._built: dict[str, _Built] = {}
        self._lock = threading.Lock()

    def gripper(self, name: str) -> Gripper | None:
        """The stored hand's envelope gripper (its `hand` names the model), None when none is stored."""
        built = self._current(name)
        return None if built is None else built.gripper

    def hand(self, name: str) -> HandModel | None:
        built = self._current(name)
        return None if built is None else built.hand

    def _current(self, name: str) -> _Built | None:
        with self.db.read() as session:
            digest = hands.hand_digest(session, name)
        with self._lock:
            built = self._built.get(name)
            if digest is None:
                self._built.pop(name, None)
                unregister_hand(name)
                return None
            if built is not None and built.sha256 == digest:
                register_hand(built.hand)
                return built
        with self.db.read() as session:
            row = hands.get_hand(session, name)
            stored = None if row is None else (dict(row.spec), bytes(row.archive), row.sha256)
        if stored is None:
            return None
        spec, archive, digest = stored
        hand = read_hand_archive(archive, parse_spec(spec), self.limits)
        built = _Built(digest, hand, envelope_gripper(hand))
        with self._lock:
            self._built[name] = built
            register_hand(hand)
        return built

    def add(self, archive: bytes, spec_text: str, limits: JsonLimits | None = None) -> Gripper:
        """Check and store a new hand: InvalidInput for a description that does not build, Conflict for a
        taken name."""
        parsed = parse_json(spec_text, "spec", limits, "send the hand's JSON as API.md's Grippers v3 shows")
        try:
            spec = parse_spec(parsed)
            hand = read_hand_archive(archive, spec, self.limits)
            gripper = envelope_gripper(hand)
        except HandError as error:
            raise InvalidInput(str(error)) from error
        digest = hashlib.sha256(archive + json.dumps(spec.to_dict(), sort_keys=True).encode()).hexdigest()
        try:
            with self.db.write() as session:
                if hands.hand_digest(session, spec.name) is not None:
                    raise Conflict(
                        f"a hand named {spec.name!r} is stored; DELETE /grippers/{spec.name} first"
                    )
                hands.put_hand(session, spec.name, spec.to_dict(), archive, digest)
        except IntegrityError as error:  # Postgres: a concurrent POST of the same name came first
            raise Conflict(f"a hand named {spec.name!r} is stored") from error
        with self._lock:
            self._built[spec.name] = _Built(digest, hand, gripper)
            register_hand(hand)
        return gripper

    def names(self) -> list[str]:
        with self.db.read() as session:
            return hands.hand_names(session)

    def delete(self, name: str) -> None:
        """Remove a stored hand; NotFound when none has that name, Conflict while stored grasps use it."""
        with self.db.write() as session:
            if hands.hand_digest(session, name) is None:
                raise NotFound(f"no stored hand is named {name!r}; GET /grippers lists them")
            users = hands.parts_planned_for(session, name)
            if users:
                raise Conflict(
                    f"{users} stored part(s) hold grasps planned for {name!r}; delete their objects first"
                )
            hands.delete_hand(session, name)
        with self._lock:
            self._built.pop(name, None)
            unregister_hand(name)


_installed: StoredHands | None = None


def install(stored: StoredHands) -> None:
    """Let gripper names and hand names resolve to this store's hands (beside the presets)."""
    global _installed
    _installed = stored
    set_named_grippers(stored.gripper)
    set_hand_finder(stored.hand)


def uninstall(stored: StoredHands) -> None:
    """Undo install when this store is the one installed (its service is closing)."""
    global _installed
    if _installed is stored:
        _installed = None
        set_named_grippers(None)
        set_hand_finder(None)


def gripper_detail(gripper: Gripper) -> dict[str, Any]:
    """What GET /grippers shows of a gripper: its box form, and for a modelled hand its kinematics."""
    extents, transforms = gripper.collision_geometry()
    boxes = [
        {"name": name, "extents": e.tolist(), "centre": t[:3, 3].tolist()}
        for name, e, t in zip(("finger -x", "finger +x", "palm"), extents, transforms, strict=True)
    ]
    out: dict[str, Any] = {**gripper.to_dict(), "boxes_at_max_opening": boxes}
    if gripper.hand:
        hand = hand_named(gripper.hand)
        out.update(hand.summary())
        out["frame"] = frame_note(hand)
        widths = np.linspace(hand.max_opening, hand.min_opening, 9)
        out["joint_values"] = [
            {"width": round(float(w), 6), hand.finger_joint: round(float(hand.q_of_width(w)), 6),
             "tcp_depth": round(float(hand.tcp_depth(w)), 6)}
            for w in widths
        ]  # fmt: skip
    return out


def frame_note(hand: HandModel) -> str:
    """How the gripper frame (z approach, x closing, origin at the mounting face) relates to the
    description's base link frame."""
    rotation = hand.frame[:3, :3]
    if np.allclose(hand.frame, np.eye(4)):
        return f"the gripper frame is {hand.base_link}'s own frame (x closing, z approach)"
    turn = np.degrees(np.arctan2(rotation[1, 0], rotation[0, 0]))
    if np.allclose(rotation[2], [0.0, 0.0, 1.0]) and np.allclose(hand.frame[:3, 3], 0.0):
        return (
            f"the gripper frame is {hand.base_link}'s frame turned {turn:+.0f} degrees about z "
            f"(gripper_from_{hand.base_link}), so that x is the closing direction"
        )
    return f"gripper_from_{hand.base_link} = {np.round(hand.frame, 6).tolist()}"
