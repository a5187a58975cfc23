"""Queued stores: GET /jobs/{id}, and the async branch of POST /parts (202 with the job)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Literal

from fastapi import APIRouter, Path, Request, UploadFile
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from service.api import render as views
from service.api.bodies import CheckedRoute
from service.api.deps import NoNul, Svc, read_upload
from service.api.schemas import Problem, StoredObjectOut, problem_responses
from service.app import store_jobs as jobs
from service.app.grippers import resolve_gripper
from service.store.models import JobRow

router = APIRouter(route_class=CheckedRoute, tags=["jobs"])

JobId = Annotated[
    str, Path(min_length=1, max_length=64, description="a job's id (POST /parts?async=true)"), NoNul
]


class JobResult(BaseModel):
    object_id: int = Field(description="the stored object (GET /objects/{id})")


class JobOut(BaseModel):
    id: str
    state: Literal["queued", "running", "done", "failed"]
    sha256: str
    name: str
    progress: float = Field(ge=0, le=1, description="fraction done, 0..1")
    message: str = Field(description="the stage: queued, reading, segmenting, planning, storing, done")
    result: JobResult | None = Field(None, description="when done: the stored object's id")
    problem: Problem | None = Field(
        None, description="when failed: what the synchronous request would answer"
    )
    attempts: int = Field(description="deliveries to a worker; more than 1 after a worker died mid-job")
    created_at: datetime
    updated_at: datetime


class JobSubmittedOut(BaseModel):
    job: JobOut


def job_view(row: JobRow) -> dict:
    return {
        "id": row.id,
        "state": row.state,
        "sha256": row.sha256,
        "name": row.name,
        "progress": row.progress,
        "message": row.message,
        "result": {"object_id": row.object_id} if row.state == "done" and row.object_id else None,
        "problem": row.problem if row.state == "failed" else None,
        "attempts": row.attempts,
        "created_at": _utc(row.created_at),
        "updated_at": _utc(row.updated_at),
    }


def _utc(moment: datetime) -> datetime:
    """SQLite hands timestamps back without their zone; they are UTC."""
    return moment if moment.tzinfo is not None else moment.replace(tzinfo=UTC)


@router.get(
    "/jobs/{job_id}",
    response_model=JobOut,
    summary="A queued store's state and progress",
    responses={
        **problem_responses(404, 422, 503),
        404: problem_responses(404)[404] | {"description": "no job has that id"},
    },
)
def get_job(svc: Svc, job_id: JobId) -> dict:
    """A queued store: its state, progress, and the stored object's id or the problem once it ended."""
    return job_view(jobs.get_job(svc, job_id))


def submit_parts(
    svc: Svc,
    request: Request,
    mesh: UploadFile,
    file_format: str | None,
    *,
    name: str,
    category: str | None,
    **fields: object,
) -> JSONResponse:
    """POST /parts?async=true: 202 with the job (and Location), or 200 with the stored object.

    Only the format, size and gripper are checked here; the mesh is read by the worker, and an unusable
    one makes the job fail with the 422 problem the synchronous request would answer."""
    gripper, width = fields.pop("gripper"), fields.pop("gripper_width")
    resolve_gripper(gripper, width)  # type: ignore[arg-type]
    data, fmt = read_upload(svc, mesh, file_format)
    params = {**fields, "gripper": gripper, "gripper_width": width}
    submission = jobs.submit_store(
        svc,
        request.app.state.queue,
        data,
        fmt,
        name=name,
        category=category,
        params=params,  # type: ignore[arg-type]
    )
    if submission.stored is not None:
        body = {**views.stored_object_view(submission.stored.row), "stored_before": True, "warnings": []}
        answer = _wire(StoredObjectOut, body)
        if submission.job is not None:
            answer["job"] = _wire(JobOut, job_view(submission.job))
        location = f"/objects/{submission.stored.row.id}"
        return JSONResponse(answer, status_code=200, headers={"Location": location})
    assert submission.job is not None
    location = f"/jobs/{submission.job.id}"
    answer = _wire(JobSubmittedOut, {"job": job_view(submission.job)})
    return JSONResponse(answer, status_code=202, headers={"Location": location})


def _wire(model: type[BaseModel], body: dict) -> dict:
    """The body as the route's response model writes it, so that a time reads the same in every answer
    (UTC with 'Z', as GET /jobs/{id} and GET /objects give it)."""
    return model.model_validate(body).model_dump(mode="json")
