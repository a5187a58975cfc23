"""GET /health."""

from __future__ import annotations

from fastapi import APIRouter

from service import usecases
from service.deps import Svc
from service.schemas import HealthOut

router = APIRouter(tags=["service"])


@router.get("/health", response_model=HealthOut, summary="Liveness and what is stored")
def health(svc: Svc) -> dict:
    """Liveness and what is stored."""
    return usecases.health(svc)
