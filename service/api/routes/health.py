"""GET /health."""

from __future__ import annotations

from fastapi import APIRouter, Response

from service.api.deps import Svc
from service.api.schemas import HealthOut
from service.app import usecases

router = APIRouter(tags=["service"])


@router.get(
    "/health",
    response_model=HealthOut,
    response_model_exclude_none=True,
    summary="Liveness and what is stored",
    responses={503: {"model": HealthOut, "description": "the database cannot be reached (degraded)"}},
)
def health(svc: Svc, response: Response) -> dict:
    """Liveness and what is stored; 503 with status 'degraded' when the database does not answer."""
    body = usecases.health(svc)
    if body["status"] != "ok":
        response.status_code = 503
        response.headers["Retry-After"] = "5"
    return body
