"""The gripper a request names: a preset or a JSON object, with `gripper_width` overriding its opening.

Stored grasps carry a label of the gripper they were planned for: the preset's name when the gripper is
a preset exactly, else the gripper's JSON (a preset whose opening was overridden is stored as JSON too).
"""

from __future__ import annotations

import json
from typing import Any

from gtp.gripper import PRESETS, Gripper, GripperError, get_gripper
from gtp.jsonlimits import JsonLimits
from service.api.jsonin import parse_json
from service.errors import InvalidInput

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
