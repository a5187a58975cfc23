"""The gripper a request names: a preset or a JSON object, with `gripper_width` overriding its opening.

Stored grasps carry a label of the gripper they were planned for: the preset's name when the gripper is
a preset exactly, else the gripper's JSON (a preset whose opening was overridden is stored as JSON too).
"""

from __future__ import annotations

import json
from typing import Any

from gtp.gripper import PRESETS, Gripper, GripperError, get_gripper
from service.errors import InvalidInput


def resolve_gripper(spec: str | Gripper | None = None, width: float | None = None) -> Gripper:
    """The Gripper of a form field (preset name, JSON object text, or None: the default preset).

    width, when given, overrides its largest opening. A bad description is InvalidInput (422) with
    gtp's sentence saying what to change.
    """
    try:
        gripper = spec if isinstance(spec, Gripper) else get_gripper(_parsed(spec))
        return gripper if width is None else gripper.with_opening(width)
    except GripperError as error:
        raise InvalidInput(str(error)) from error


def _parsed(spec: str | None) -> str | dict[str, Any] | None:
    """None, a preset name, or the JSON object a field's text holds."""
    if spec is None or not spec.strip():
        return None
    text = spec.strip()
    if not text.startswith("{"):
        return text
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise GripperError(
            f"the gripper field is not valid JSON ({error.msg} at character {error.pos}); send a preset "
            f"name ({', '.join(sorted(PRESETS))}) or a JSON object as GET /grippers shows"
        ) from error
    return data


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
