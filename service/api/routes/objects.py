"""Stored objects and parts: POST /parts, GET/DELETE /objects, GET /parts."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import APIRouter, Depends, Form, Query, Request, Response
from fastapi.responses import JSONResponse

from gtp.defaults import DEFAULT_MU
from service.api import render as views
from service.api.bodies import CheckedRoute
from service.api.deps import (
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
    read_upload,
    require_key,
)
from service.api.openapi import WRITE_SECURITY
from service.api.routes.queued import JobSubmittedOut, submit_parts
from service.api.schemas import (
    ObjectDetailOut,
    ObjectOut,
    PartDetailOut,
    PartOut,
    StoredObjectOut,
    problem_responses,
)
from service.app import usecases
from service.app.grippers import resolve_gripper

router = APIRouter(route_class=CheckedRoute, tags=["store"])

_ASYNC = "queue the store as a job (needs GTP_BROKER_URL and a `gtp worker`): 202 with the job"
AsyncQuery = Annotated[bool, Query(alias="async", description=_ASYNC)]
AsyncField = Annotated[bool, Form(alias="async", description=_ASYNC)]


def _slot_unless_async(
    request: Request, async_query: AsyncQuery = False, async_field: AsyncField = False
) -> Iterator[None]:
    """A heavy slot for a synchronous store; none for an async one, which only queues the job (so a
    slow broker never holds a slot other requests wait for)."""
    if async_query or async_field:
        yield
        return
    with request.app.state.admission.slot():
        yield


PARTS_SLOT = Depends(_slot_unless_async, scope="function")


@router.post(
    "/parts",
    response_model=StoredObjectOut,
    status_code=201,
    summary="Store an object: segment it, plan grasps per part",
    responses={
        200: {
            "model": StoredObjectOut,
            "description": "these bytes were already stored: the stored object, `stored_before: true`",
        },
        202: {"model": JobSubmittedOut, "description": "async: queued as a job (Location: /jobs/{id})"},
        **problem_responses(401, 413, 415, 422, 503),
    },
    dependencies=[Depends(require_key), PARTS_SLOT],
    openapi_extra=WRITE_SECURITY,
)
def post_parts(
    svc: Svc,
    request: Request,
    response: Response,
    mesh: MeshField,
    name: NameField,
    category: CategoryField = None,
    grasps_per_part: Annotated[
        int,
        Form(
            ge=0,
            le=1024,
            description="grasps planned per part; 0 stores the parts without grasps (a warning says "
            "so), to add grasps to later with POST /objects/{id}/grasps",
        ),
    ] = 64,
    gripper: GripperField = None,
    gripper_width: WidthField = None,
    mu: MuField = DEFAULT_MU,
    file_format: FormatField = None,
    async_query: AsyncQuery = False,
    async_field: AsyncField = False,
) -> dict | JSONResponse:
    """Segment the mesh, plan robot grasps per part for the gripper and store it all (201); the same
    bytes again: 200. With async=true (query or form field): queued as a job for `gtp worker`, 202."""
    if async_query or async_field:
        fields = {
            "grasps_per_part": grasps_per_part,
            "mu": mu,
            "gripper": gripper,
            "gripper_width": gripper_width,
        }
        return submit_parts(svc, request, mesh, file_format, name=name, category=category or None, **fields)
    hand = resolve_gripper(gripper, gripper_width)
    data, fmt = read_upload(svc, mesh, file_format)
    stored, loaded = usecases.store_upload(
        svc,
        data,
        fmt,
        name=name,
        category=category or None,
        grasps_per_part=grasps_per_part,
        mu=mu,
        gripper=hand,
    )
    response.status_code = 201 if stored.created else 200
    response.headers["Location"] = f"/objects/{stored.row.id}"
    return {
        **views.stored_object_view(stored.row),
        "stored_before": not stored.created,
        "warnings": usecases.store_warnings(stored, loaded, grasps_per_part),
    }


@router.get(
    "/objects",
    response_model=list[ObjectOut],
    summary="List stored objects",
    responses={
        200: {
            "description": "a page of objects by id; the total is in X-Total-Count, the next page in Link",
            "headers": {
                "X-Total-Count": {"description": "objects stored in all", "schema": {"type": "integer"}},
                "Link": {"description": '<...?after_id=N&limit=L>; rel="next" while more may follow'},
            },
        },
        **problem_responses(422, 503),
    },
)
def get_objects(
    svc: Svc,
    request: Request,
    response: Response,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    after_id: Annotated[
        int | None,
        Query(ge=0, le=MAX_ID, description="keyset paging: objects with a larger id (the Link header's)"),
    ] = None,
    offset: Annotated[int, Query(ge=0, le=MAX_ID, description="ignored when after_id is given")] = 0,
) -> list[dict]:
    """Stored objects, oldest first: a JSON array, with the total and the next page in headers."""
    rows, total = usecases.page_objects(svc, limit=limit, after_id=after_id, offset=offset)
    response.headers["X-Total-Count"] = str(total)
    _link_next(request, response, rows, limit)
    return [views.object_view(r) for r in rows]


@router.get(
    "/objects/{object_id}",
    response_model=ObjectDetailOut,
    summary="One stored object with its parts",
    responses=problem_responses(404, 422, 503),
)
def get_object(svc: Svc, object_id: ObjectId) -> dict:
    """One stored object with its parts."""
    return views.object_detail_view(usecases.get_object(svc, object_id))


@router.delete(
    "/objects/{object_id}",
    status_code=204,
    summary="Delete a stored object with its parts and grasps",
    responses=problem_responses(401, 404, 422, 503),
    dependencies=[Depends(require_key)],
    openapi_extra=WRITE_SECURITY,
)
def delete_object(svc: Svc, object_id: ObjectId) -> Response:
    """Remove the object with its parts and grasps."""
    usecases.delete_object(svc, object_id)
    return Response(status_code=204)


@router.get(
    "/parts", response_model=list[PartOut], summary="List stored parts", responses=problem_responses(422, 503)
)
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
    _link_next(request, response, rows, limit)
    return [views.part_view(r) for r in rows]


def _link_next(request: Request, response: Response, rows: list, limit: int) -> None:
    """Keyset paging: a full page gets `Link: <...>; rel="next"`, the same query after its last id."""
    if len(rows) == limit:
        following = request.url.include_query_params(after_id=rows[-1].id, limit=limit).remove_query_params(
            "offset"
        )
        response.headers["Link"] = f'<{following}>; rel="next"'


@router.get(
    "/parts/{part_id}",
    response_model=PartDetailOut,
    summary="One stored part with its grasps",
    responses=problem_responses(404, 422, 503),
)
def get_part(svc: Svc, part_id: PartId) -> dict:
    """One stored part with its grasps."""
    return views.part_detail_view(usecases.get_part(svc, part_id))
