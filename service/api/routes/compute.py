"""Work on an uploaded mesh that stores nothing: POST /segment, /grasps and /transfer."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import APIRouter, Depends, Form, UploadFile

from gtp.defaults import DEFAULT_METHOD, DEFAULT_MU
from gtp.hand import approach_width
from gtp.meshfile import LoadedMesh
from gtp.outcome import TransferOutcome
from gtp.pipeline import TransferRequest
from service.api import cloud_input
from service.api import render as views
from service.api.bodies import CheckedRoute
from service.api.cloud_input import PartialField
from service.api.deps import (
    HEAVY,
    ExcludedIds,
    FormatField,
    GripperField,
    MaxGraspsField,
    MeshField,
    MethodField,
    MuField,
    OptionalMeshField,
    RankByField,
    SupportPlaneField,
    Svc,
    TaskField,
    TopKField,
    TransferRankByField,
    WidthField,
    load_upload,
)
from service.api.jsonin import limits_of
from service.api.schemas import PlanOut, SegmentOut, TransferOut, problem_responses
from service.app import transfers as transfer
from service.app import usecases
from service.app.grippers import resolve_gripper
from service.app.pose_evaluation import parse_support_plane
from service.app.usecases import Service

router = APIRouter(
    route_class=CheckedRoute,
    tags=["compute"],
    responses=problem_responses(413, 415, 422, 503),
    dependencies=[HEAVY],
)


@router.post("/segment", response_model=SegmentOut, summary="Cut a mesh into superquadric parts")
def post_segment(
    svc: Svc, mesh: OptionalMeshField = None, partial: PartialField = None, file_format: FormatField = None
) -> dict:
    """The mesh's superquadric parts and the part index of every face (or of a view's object points)."""
    cloud_input.neither(mesh, partial)
    if partial is not None:
        return cloud_input.segment_answer(svc, partial)
    assert mesh is not None
    _, loaded = load_upload(svc, mesh, file_format)
    out = views.segment_view(usecases.segment(svc, loaded.mesh), loaded)
    return {**out, "warnings": list(loaded.warnings)}


@router.post(
    "/grasps", response_model=PlanOut, summary="Plan grasps on a whole mesh, a cloud or a depth image"
)
def post_grasps(
    svc: Svc,
    mesh: OptionalMeshField = None,
    partial: PartialField = None,
    n: Annotated[int, Form(ge=1, le=4096)] = 64,
    gripper: GripperField = None,
    gripper_width: WidthField = None,
    mu: MuField = DEFAULT_MU,
    rank_by: RankByField = "quality",
    file_format: FormatField = None,
    support_plane: SupportPlaneField = None,
) -> dict:
    """Robust, collision-free grasps for the gripper planned directly on the whole mesh, best first."""
    hand = resolve_gripper(gripper, gripper_width)
    cloud_input.neither(mesh, partial)
    if partial is not None:
        return cloud_input.plan_answer(svc, partial, n, gripper=hand, mu=mu, rank_by=rank_by)
    assert mesh is not None
    plane = parse_support_plane(support_plane, limits_of(svc.settings))
    _, loaded = load_upload(svc, mesh, file_format)
    if rank_by == "predicted_success":
        rated = usecases.plan_rated(svc, loaded.mesh, n, gripper=hand, mu=mu, plane=plane)
        view = views.plan_view(rated.result, loaded.watertight, rank_by, rated.predicted, rated.prior)
    else:
        result = usecases.plan(svc, loaded.mesh, n, gripper=hand, mu=mu, plane=plane)
        view = views.plan_view(result, loaded.watertight, rank_by)
    return {**views.with_opening(view, approach_width(hand)), "warnings": list(loaded.warnings)}


@dataclass(frozen=True)
class TransferForm:
    """The form fields of POST /transfer, declared once in transfer_form (POST /transfer/view takes
    them too)."""

    mesh: UploadFile
    file_format: str | None
    top_k: int
    max_grasps: int
    gripper: str | None
    gripper_width: float | None
    mu: float
    rank_by: str | None
    exclude_object_id: list[int] | None
    method: str
    task: str | None
    support_plane: str | None = None


def transfer_form(
    mesh: MeshField,
    top_k: TopKField = 3,
    max_grasps: MaxGraspsField = 100,
    gripper: GripperField = None,
    gripper_width: WidthField = None,
    mu: MuField = DEFAULT_MU,
    rank_by: TransferRankByField = None,
    exclude_object_id: ExcludedIds = None,
    method: MethodField = DEFAULT_METHOD,
    file_format: FormatField = None,
    task: TaskField = None,
    support_plane: SupportPlaneField = None,
) -> TransferForm:
    """The fields of POST /transfer, read and checked by FastAPI."""
    return TransferForm(
        mesh, file_format, top_k, max_grasps, gripper, gripper_width, mu, rank_by, exclude_object_id, method,
        task, support_plane,
    )  # fmt: skip


TransferFields = Annotated[TransferForm, Depends(transfer_form)]


@router.post("/transfer", response_model=TransferOut, summary="Carry stored grasps over to a new mesh")
def post_transfer(svc: Svc, form: TransferFields) -> TransferOut:
    """Grasps for the mesh carried over from the most similar stored parts, posed for the gripper."""
    return transfer_answer(*transfer_upload(svc, form))


def transfer_answer(outcome: TransferOutcome, loaded: LoadedMesh, opening: float) -> TransferOut:
    """A transfer's outcome as the response schema: the one mapping of POST /transfer and its viewer
    (each grasp with the opening its gripper approached with)."""
    warnings = [*loaded.warnings, *outcome.warnings]
    view = views.with_opening(views.transfer_view(outcome, loaded.watertight), opening)
    return TransferOut.model_validate({**view, "warnings": warnings})


def transfer_upload(svc: Service, form: TransferForm) -> tuple[TransferOutcome, LoadedMesh, float]:
    """The transfer of an uploaded mesh with the fields of POST /transfer (also behind its viewer), and
    the opening its gripper approached with."""
    hand = resolve_gripper(form.gripper, form.gripper_width)
    plane = parse_support_plane(form.support_plane, limits_of(svc.settings))
    _, loaded = load_upload(svc, form.mesh, form.file_format)
    task = form.task.strip().lower() if form.task and form.task.strip() else None
    request = TransferRequest(
        top_k=form.top_k, max_grasps=form.max_grasps, gripper=hand, mu=form.mu,
        exclude_object_ids=frozenset(form.exclude_object_id or ()), method=form.method, rank_by=form.rank_by,
        task=task, support_plane=None if plane is None else tuple(plane.tolist()),
    )  # fmt: skip
    return transfer.transfer_mesh(svc, loaded.mesh, request), loaded, approach_width(hand)
