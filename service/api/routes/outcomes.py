"""Grasp knowledge: GET /grasps/{id}, outcomes, tags, and labelled grasps imported onto a stored object."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, File, Form, Path, UploadFile

from service.api import render as views
from service.api.bodies import CheckedRoute
from service.api.deps import (
    HEAVY,
    MAX_ID,
    GripperField,
    MuField,
    NoNul,
    ObjectId,
    PartId,
    Svc,
    WidthField,
    read_file,
    require_key,
)
from service.api.problems import PROBLEMS
from service.api.schemas import GraspDetailOut, ImportOut, OutcomeIn, TagsIn, TagsOut
from service.app import grasp_knowledge as knowledge
from service.errors import InvalidInput

router = APIRouter(route_class=CheckedRoute, tags=["knowledge"], responses=PROBLEMS)

GraspId = Annotated[int, Path(ge=1, le=MAX_ID, description="a stored grasp's id")]
WRITE = [Depends(require_key)]
CONFLICT: dict[int | str, dict[str, Any]] = {
    409: PROBLEMS[422] | {"description": "the object was stored without its mesh"}
}


@router.get(
    "/grasps/{grasp_id}", response_model=GraspDetailOut, summary="One stored grasp with what is known of it"
)
def get_grasp(svc: Svc, grasp_id: GraspId) -> dict:
    """One stored grasp with its outcomes, success estimate and tags."""
    return views.grasp_detail_view(knowledge.grasp_knowledge(svc, grasp_id))


@router.post(
    "/grasps/{grasp_id}/outcomes",
    response_model=GraspDetailOut,
    status_code=201,
    dependencies=WRITE,
    summary="Record a trial of a stored grasp",
)
def post_outcome(svc: Svc, grasp_id: GraspId, outcome: OutcomeIn) -> dict:
    """Record one trial of the grasp (a robot cell's, a simulation's); the grasp with its new estimate."""
    if "\x00" in outcome.source or "\x00" in (outcome.note or ""):
        raise InvalidInput("source and note must not contain NUL (\\x00) characters; remove them")
    known = knowledge.record_outcome(
        svc, grasp_id, success=outcome.success, source=outcome.source, note=outcome.note
    )
    return views.grasp_detail_view(known)


@router.put("/parts/{part_id}/tags", response_model=TagsOut, dependencies=WRITE, summary="Set a part's tags")
def put_part_tags(svc: Svc, part_id: PartId, body: TagsIn) -> dict:
    """Set the part's tags ('avoid': transfer takes no grasps from it)."""
    return {"tags": knowledge.tag(svc, "part", part_id, body.tags, replace=True)}


@router.post("/parts/{part_id}/tags", response_model=TagsOut, dependencies=WRITE, summary="Tag a part")
def post_part_tags(svc: Svc, part_id: PartId, body: TagsIn) -> dict:
    """Add tags to the part."""
    return {"tags": knowledge.tag(svc, "part", part_id, body.tags, replace=False)}


@router.put(
    "/grasps/{grasp_id}/tags", response_model=TagsOut, dependencies=WRITE, summary="Set a grasp's tags"
)
def put_grasp_tags(svc: Svc, grasp_id: GraspId, body: TagsIn) -> dict:
    """Set the grasp's tags."""
    return {"tags": knowledge.tag(svc, "grasp", grasp_id, body.tags, replace=True)}


@router.post("/grasps/{grasp_id}/tags", response_model=TagsOut, dependencies=WRITE, summary="Tag a grasp")
def post_grasp_tags(svc: Svc, grasp_id: GraspId, body: TagsIn) -> dict:
    """Add tags to the grasp."""
    return {"tags": knowledge.tag(svc, "grasp", grasp_id, body.tags, replace=False)}


@router.post(
    "/objects/{object_id}/grasps",
    response_model=ImportOut,
    status_code=201,
    responses=CONFLICT,
    dependencies=[*WRITE, HEAVY],
    summary="Import labelled grasps onto a stored object",
)
def post_object_grasps(
    svc: Svc,
    object_id: ObjectId,
    grasps: Annotated[
        UploadFile,
        File(
            description="ACRONYM-style HDF5 (grasps/transforms, optional flex labels) "
            'or JSON [{"pose", "success"?}]'
        ),
    ],
    gripper: GripperField = None,
    gripper_width: WidthField = None,
    source: Annotated[str, Form(min_length=1, max_length=100), NoNul] = "import",
    mu: MuField = 0.5,
) -> dict:
    """Check given gripper poses (frame of the mesh as uploaded) on the stored object, store those that
    hold on one part, and record their labels as outcomes."""
    data = read_file(svc, grasps, "grasps")
    result = knowledge.import_grasps(
        svc, object_id, data, gripper=gripper, gripper_width=gripper_width, source=source, mu=mu
    )
    return views.import_view(result)
