"""JSON sent by a client (form fields, files, bodies), read within the limits of the settings.

Every parser of user JSON goes through `parse_json`: a text past GTP_MAX_JSON_BYTES is a 413, anything
else that is not JSON within GTP_MAX_JSON_DEPTH and GTP_MAX_JSON_NUMBER_CHARS a 422 naming the field.
"""

from __future__ import annotations

from typing import Any

from gtp.jsonlimits import JsonLimits, JsonRefused, loads_bounded
from service.errors import InvalidInput, PayloadTooLarge
from service.settings import Settings

_DEFAULTS = Settings.model_fields


def limits_of(settings: Settings | None) -> JsonLimits:
    """The JSON limits of these settings (the defaults without any)."""
    if settings is None:
        return JsonLimits(
            max_bytes=int(_DEFAULTS["max_json_bytes"].default),
            max_depth=int(_DEFAULTS["max_json_depth"].default),
            max_number_chars=int(_DEFAULTS["max_json_number_chars"].default),
        )
    return JsonLimits(
        max_bytes=settings.max_json_bytes,
        max_depth=settings.max_json_depth,
        max_number_chars=settings.max_json_number_chars,
    )


def parse_json(text: str | bytes, field: str, limits: JsonLimits | None = None, hint: str = "") -> Any:
    """The value of the JSON a client sent as `field`; PayloadTooLarge past the size limit (413),
    InvalidInput (422) for anything else that is not JSON within the limits. `hint` says what to send."""
    try:
        return loads_bounded(text, limits or limits_of(None), f"field '{field}'")
    except JsonRefused as error:
        detail = str(error)
        if error.limit is not None:
            detail += f" (GTP_{error.limit.replace('max_', 'MAX_JSON_').upper()})"
        detail = f"{detail}; {hint}" if hint else detail
        if error.too_large:
            raise PayloadTooLarge(detail) from error
        raise InvalidInput(detail) from error
