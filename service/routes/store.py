"""Stored objects and parts: POST /parts, GET/DELETE /objects, GET /parts."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Form, Query, Request, Response

from service import usecases, views
from service.deps import (
    HEAVY,
    MAX_ID,
    CategoryField,
    CategoryQuery,
    FormatField,
    GripperField,
    MeshField,
    MuField,
    NameField,
    ObjectId,
    Offset,
    PartId,
    Svc,
    WidthField,
    load_upload,
    require_key,
)
from service.grippers import resolve_gripper
from service.problems import PROBLEMS
from service.schemas import ObjectDetailOut, ObjectOut, PartDetailOut, PartOut, StoredObjectOut

router = APIRouter(tags=["store"])


@router.post(
    "/parts",
    response_model=StoredObjectOut,
    status_code=201,
    responses={200: {"description": "the same bytes were already stored"}, **PROBLEMS},
    dependencies=[Depends(require_key), HEAVY],
)
def post_parts(
    svc: Svc,
    response: Response,
    mesh: MeshField,
    name: NameField,
    category: CategoryField = None,
    grasps_per_part: Annotated[int, Form(ge=0, le=1024)] = 64,
    gripper: GripperField = None,
    gripper_width: WidthField = None,
    mu: MuField = 0.5,
    file_format: FormatField = None,
) -> dict:
    """Segment the mesh, plan robot grasps per part for the gripper and store it all (201); the same
    bytes again: 200."""
    hand = resolve_gripper(gripper, gripper_width)
    data, loaded = load_upload(svc, mesh, file_format)
    stored = usecases.store_object(
        svc,
        data,
        loaded,
        name=name,
        category=category or None,
        grasps_per_part=grasps_per_part,
        mu=mu,
        gripper=hand,
    )
    response.status_code = 201 if stored.created else 200
    return {**views.stored_object_view(stored.row), "warnings": list(loaded.warnings)}


@router.get("/objects", response_model=list[ObjectOut])
def get_objects(
    svc: Svc,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Offset = 0,
) -> list[dict]:
    """Stored objects, oldest first."""
    return [views.object_view(r) for r in usecases.list_objects(svc, limit=limit, offset=offset)]


@router.get("/objects/{object_id}", response_model=ObjectDetailOut, responses=PROBLEMS)
def get_object(svc: Svc, object_id: ObjectId) -> dict:
    """One stored object with its parts."""
    return views.object_detail_view(usecases.get_object(svc, object_id))


@router.delete(
    "/objects/{object_id}", status_code=204, responses=PROBLEMS, dependencies=[Depends(require_key)]
)
def delete_object(svc: Svc, object_id: ObjectId) -> Response:
    """Remove the object with its parts and grasps."""
    usecases.delete_object(svc, object_id)
    return Response(status_code=204)


@router.get("/parts", response_model=list[PartOut])
def get_parts(
    svc: Svc,
    request: Request,
    response: Response,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Offset = 0,
    category: CategoryQuery = None,
    after_id: Annotated[int, Query(ge=0, le=MAX_ID, description="only parts with a larger id")] = 0,
) -> list[dict]:
    """Stored parts by id, optionally only those of objects of one category. A full page carries
    `Link: <...>; rel="next"`, the same query from after its last id (keyset paging, no count)."""
    rows = usecases.list_parts(svc, limit=limit, offset=offset, category=category, after_id=after_id)
    if len(rows) == limit:
        following = request.url.remove_query_params("offset").include_query_params(after_id=rows[-1].id)
        response.headers["Link"] = f'<{following}>; rel="next"'
    return [views.part_view(r) for r in rows]


@router.get("/parts/{part_id}", response_model=PartDetailOut, responses=PROBLEMS)
def get_part(svc: Svc, part_id: PartId) -> dict:
    """One stored part with its grasps."""
    return views.part_detail_view(usecases.get_part(svc, part_id))
