"""Work on an uploaded mesh that stores nothing: POST /segment, /grasps and /transfer."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form

from service import usecases, views
from service.deps import FormatField, MeshField, MuField, Svc, WidthField, load_upload
from service.schemas import PlanOut, SegmentOut, TransferMethod, TransferOut, problem_responses

router = APIRouter(tags=["compute"], responses=problem_responses(413, 415, 422))


@router.post("/segment", response_model=SegmentOut, summary="Cut a mesh into superquadric parts")
def post_segment(svc: Svc, mesh: MeshField, file_format: FormatField = None) -> dict:
    """The mesh's superquadric parts and the part index of every face."""
    _, loaded = load_upload(svc, mesh, file_format)
    return views.segment_view(usecases.segment(svc, loaded.mesh), loaded.watertight)


@router.post("/grasps", response_model=PlanOut, summary="Plan grasps on a whole mesh")
def post_grasps(
    svc: Svc,
    mesh: MeshField,
    n: Annotated[int, Form(ge=1, le=4096)] = 64,
    gripper_width: WidthField = 0.085,
    mu: MuField = 0.5,
    file_format: FormatField = None,
) -> dict:
    """Grasps planned directly on the whole mesh, best quality first."""
    _, loaded = load_upload(svc, mesh, file_format)
    result = usecases.plan(svc, loaded.mesh, n, gripper_width=gripper_width, mu=mu)
    return views.plan_view(result, loaded.watertight)


@router.post("/transfer", response_model=TransferOut, summary="Carry stored grasps over to a new mesh")
def post_transfer(
    svc: Svc,
    mesh: MeshField,
    top_k: Annotated[int, Form(ge=1, le=100)] = 3,
    max_grasps: Annotated[int, Form(ge=1, le=10_000)] = 100,
    gripper_width: WidthField = 0.085,
    mu: MuField = 0.5,
    exclude_object_id: Annotated[list[int] | None, Form()] = None,
    method: Annotated[
        TransferMethod,
        Form(
            description="'gtp' (default): parts aligned by surface registration, jaws landed and "
            "re-optimised for antipodality; 'paper': the study's superquadric-frame transfer"
        ),
    ] = "gtp",
    file_format: FormatField = None,
) -> dict:
    """Grasps for the mesh carried over from the most similar stored parts."""
    _, loaded = load_upload(svc, mesh, file_format)
    outcome = usecases.transfer_mesh(
        svc,
        loaded.mesh,
        top_k=top_k,
        max_grasps=max_grasps,
        gripper_width=gripper_width,
        mu=mu,
        exclude_object_ids=exclude_object_id or (),
        method=method,
    )
    return views.transfer_view(outcome, loaded.watertight)
